"""Which code made a run (fem_skin/io/provenance.py): a checkout's commit from git, an archive's
from the COMMIT file git archive fills in."""
import io
import subprocess
import tarfile

import pytest

from fem_skin.io import provenance


def _git(*args):
    return subprocess.run(["git", "-C", str(provenance.ROOT), *args], capture_output=True, text=True)


def test_a_git_archive_carries_its_commit(tmp_path):
    try:
        head = _git("rev-parse", "HEAD")
    except OSError:
        pytest.skip("no git")
    if head.returncode != 0:
        # an archive itself: the commit comes from COMMIT
        assert len(provenance.code_commit()) == 40
        return
    tar = subprocess.run(["git", "-C", str(provenance.ROOT), "archive", "HEAD", "fem_skin/io/COMMIT"],
                         capture_output=True, check=True).stdout
    commit = tmp_path / "COMMIT"
    commit.write_bytes(tarfile.open(fileobj=io.BytesIO(tar)).extractfile("fem_skin/io/COMMIT").read())
    assert provenance._archived_commit(commit) == head.stdout.strip()
    # the checkout's own COMMIT is the placeholder: no commit from it
    assert provenance._archived_commit() is None
    (tmp_path / "bad").write_text("not a commit\n")
    assert provenance._archived_commit(tmp_path / "bad") is None
    assert provenance._archived_commit(tmp_path / "missing") is None
