"""The bench's bookkeeping (studies/bench/bench.py), never its timings: the tet rows are the
three plain configurations and fem_skin's, compared against the fastest plain row of the same
run, each with its load; the rank rows mark timings taken on a loaded machine as not meaningful
and compare the energies."""
from __future__ import annotations

import pytest

from studies.bench import bench
from studies.bench.plain_dolfinx import PLAIN_LABELS


@pytest.fixture(scope="module")
def tet_rows():
    return bench.tet_bench([(4, 2, 2)], repeat=2)


def test_the_tet_rows_are_every_plain_configuration_and_fem_skin(tet_rows):
    assert [r["solver"] for r in tet_rows] == [*PLAIN_LABELS.values(), "fem_skin"]
    for r in tet_rows:
        assert r["converged"], r
        assert r["error"] < 1e-8
        assert len(r["runs_s"]) == 2 and r["total"] == min(r["runs_s"])
        assert 0.0 <= r["load_before"] and 0.0 <= r["load_after"]
        assert len(r["runs_load"]) == 2
    # the same problem: the same Newton iterations and energies in every row
    assert len({tuple(r["iterations"]) for r in tet_rows}) == 1
    energies = [r["energy"] for r in tet_rows]
    assert max(energies) - min(energies) <= 1e-9 * abs(energies[0])


def test_the_speed_up_is_against_the_fastest_plain_row(tet_rows):
    plain = [r for r in tet_rows if "plain" in r]
    fastest = min(plain, key=lambda r: r["total"])
    for r in tet_rows:
        assert r["fastest_plain"] == fastest["solver"]
        assert r["speedup_vs_fastest_plain"] == pytest.approx(fastest["total"] / r["total"])
    assert max(r["speedup_vs_fastest_plain"] for r in plain) == pytest.approx(1.0)


def _row(ranks, load, energies, time_s=1.0):
    return dict(case="box", ranks=ranks, ok=True, time_s=time_s, load_before=load[0],
                load_after=load[1], energies=energies)


@pytest.mark.parametrize("load, meaningful", [((0.1, 0.5), True), ((0.51, 0.2), False),
                                              ((0.2, 0.9), False), ((6.0, 7.0), False)])
def test_a_multi_rank_row_on_a_loaded_machine_is_not_meaningful(load, meaningful):
    rows = bench.compare_ranks([_row(1, (0.0, 0.0), [2.0], 2.0), _row(2, load, [2.0], 1.0)])
    two = rows[1]
    assert two["meaningful"] is meaningful
    assert ("not meaningful" in two.get("note", "")) is (not meaningful)
    assert two["speedup_vs_1_rank"] == pytest.approx(2.0)
    assert "meaningful" not in rows[0]


@pytest.mark.parametrize("delta, agree", [(0.0, True), (5e-9, True), (2e-8, False)])
def test_the_energies_of_two_ranks_are_compared_with_one_rank(delta, agree, capsys):
    e = [1178.706, 0.25]
    rows = bench.compare_ranks([_row(1, (0, 0), e), _row(2, (0, 0), [e[0] * (1 + delta), e[1]])])
    assert rows[1]["energy_difference_vs_1_rank"] == pytest.approx(delta, abs=1e-15)
    assert rows[1]["energies_agree"] is agree
    assert "energies differ by" in capsys.readouterr().out
