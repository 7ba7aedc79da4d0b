"""``HeldRun``: a fem-skin command line in a subprocess, held at a known point on every rank
(fem_skin.run.hold) so that a test signals, kills or releases it there, whatever the machine's
speed: the run cannot get past the point before the test lets it, so no outcome depends on timing.
"""
from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

from fem_skin.run.hold import ENV

# Only against a hang (a run that dies before the point is seen at once: its exit).
HANG_S = 600


class HeldRun:
    """``cmd`` (the command line, or mpirun running it on ``ranks`` ranks) started with
    ``FEM_SKIN_TEST_HOLD=POINT@FOLDER``; ``point`` is ``start`` or ``frame-N``."""

    def __init__(self, cmd: list[str], point: str, folder: Path, env: dict, cwd: Path, ranks: int = 1):
        self.folder, self.ranks = Path(folder), ranks
        self.folder.mkdir(parents=True)
        # A shell without job control starts background jobs with SIGINT ignored, and Python
        # keeps an ignored SIGINT ignored: restore the default so the test sends what a terminal
        # sends.
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env={**env, ENV: f"{point}@{self.folder}"}, cwd=cwd,
                                     preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    def _fifos(self) -> list[Path]:
        return [self.folder / f"rank{r}" for r in range(self.ranks)]

    def wait(self) -> "HeldRun":
        """Until every rank is held at the point (its FIFO exists); a run that ends first fails."""
        deadline = time.monotonic() + HANG_S
        while not all(p.exists() for p in self._fifos()):
            if self.proc.poll() is not None:
                out, err = self.proc.communicate()
                raise AssertionError(f"the run ended (exit {self.proc.returncode}) before it was held: {err}")
            assert time.monotonic() < deadline, "the run hangs before the hold"
            time.sleep(0.01)
        return self

    def release(self) -> None:
        """Every rank goes on (opening a FIFO for writing waits for its reader; closing it lets it go)."""
        for p in self._fifos():
            open(p, "wb").close()

    def rank_pids(self) -> list[int]:
        """The processes mpirun started (its children)."""
        return [int(c) for task in Path(f"/proc/{self.proc.pid}/task").iterdir()
                for c in (task / "children").read_text().split()]

    def signal(self, sig, pids=None) -> tuple[int, str]:
        """Send ``sig`` to the run (or to ``pids``); its exit code and stderr."""
        for pid in pids or [self.proc.pid]:
            os.kill(pid, sig)
        return self.finish()

    def finish(self) -> tuple[int, str]:
        _, err = self.proc.communicate(timeout=HANG_S)
        return self.proc.returncode, err
