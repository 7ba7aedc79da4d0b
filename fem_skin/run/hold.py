"""``hold``: a run stopped at a named point on every rank until a test releases it (test support).

A test that signals or kills a run must know where the run is when the signal lands, and the
run must not be able to finish first, whatever the machine's speed (issue 17: a test that waited
for a frame and then signalled failed where the run had already ended). So the run itself waits,
only when the environment variable ``FEM_SKIN_TEST_HOLD`` is set to ``POINT@FOLDER``:

- ``POINT`` is ``start`` (the command line, its signal handlers installed, before it imports
  anything heavy or reads the scene) or ``frame-N`` (after frame N is durable: its files, its
  checkpoint and stats.json naming it are written; frames completed = N + 1).
- At that point each rank R makes the FIFO ``FOLDER/rankR`` (its existence says: rank R is held
  there) and opens it for reading, which blocks until the test opens it for writing; the rank goes
  on when the test closes it (``open(FOLDER/"rankR", "wb").close()``) and removes it.

The wait is a blocking ``open``, not a sleep or a poll: a signal reaches the run's handlers
exactly as between two frames of a real run (rank 0 raises ``Interrupted`` out of the wait; the
other ranks' handler returns, and they wait on, as a rank that keeps computing would), and
SIGKILL ends the process there. Nothing of a scene file or the command line's arguments reaches
this; only the environment, and a run without the variable never stops here. The one place that
reads the variable is this module; the points are called in fem_skin.cli (``start``) and
fem_skin.run.durable (``frame-N``).
"""
import os

ENV = "FEM_SKIN_TEST_HOLD"


def hold(point: str, rank: int) -> None:
    """Wait at ``point`` (``start``, ``frame-N``) on this rank, if ``FEM_SKIN_TEST_HOLD`` names it."""
    spec = os.environ.get(ENV, "")
    wanted, sep, folder = spec.partition("@")
    if not sep or wanted != point:
        return
    fifo = os.path.join(folder, f"rank{rank}")
    os.mkfifo(fifo)
    with open(fifo, "rb") as released:          # blocks until the test opens it for writing
        released.read()                         # and returns at its close
    os.unlink(fifo)
