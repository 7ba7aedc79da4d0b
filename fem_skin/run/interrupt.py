"""``Interrupted``: a termination signal turned into an exception, so that a run records it.
Its own module, with no imports, so that the command line installs its handler before anything
heavy (dolfinx) is imported."""


class Interrupted(BaseException):
    """SIGTERM or SIGINT (the CLI's handler raises it); a BaseException, so that no
    ``except Exception`` on the way swallows it."""

    def __init__(self, signal_name: str):
        super().__init__(signal_name)
        self.signal_name = signal_name
