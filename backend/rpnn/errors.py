"""One exception type for every user-facing failure.

Each error names what is wrong (a file, a field) and how to fix it; the CLI prints
it and exits non-zero without writing any output.
"""


class RpnnError(Exception):
    """A user-facing error: `problem` says what is wrong, `fix` what to do about it."""

    def __init__(self, problem: str, fix: str = "") -> None:
        self.problem = problem
        self.fix = fix
        super().__init__(f"{problem}" + (f"\n  fix: {fix}" if fix else ""))
