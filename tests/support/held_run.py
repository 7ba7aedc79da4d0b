"""``python -m tests.support.held_run FRAME fem-skin-arguments...``: the fem-skin command line, held
on every rank once frame FRAME is durable, until a signal ends it.

A test that interrupts a run must know where the run is when the signal lands. Waiting for a frame
and then signalling is a race (a fast machine finishes the run first: issue 17), so the run itself
waits: after FRAME is on disk (``DurableRun.run``'s ``on_frame``, called once the frame's files,
checkpoint and stats.json are written) each rank prints ``HELD_LINE`` with its rank on stdout and
blocks in ``signal.pause()``. SIGINT and SIGTERM then reach the run's own handlers in the main thread
exactly as between two frames of a real run; SIGKILL ends it there. The frames completed are
FRAME + 1 whatever the machine's speed.
"""
import signal
import sys

HELD_LINE = "held-run: held after frame"


def main(argv: list[str]) -> int:
    frame, cli_args = int(argv[0]), argv[1:]
    from fem_skin.run import durable
    from fem_skin.cli import main as cli

    original = durable.DurableRun.run

    def held_run(self, progress=True, on_frame=None, resume=False):
        def on_frame_then_hold(res):
            if on_frame is not None:
                on_frame(res)
            if res.ok and res.frame == frame:
                print(f"{HELD_LINE} {frame} on rank {self.sim.comm.rank}", flush=True)
                while True:
                    signal.pause()
        return original(self, progress, on_frame_then_hold, resume)

    durable.DurableRun.run = held_run
    return cli(cli_args)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
