"""The errors every layer may raise: the bottom floor of the package (it imports nothing of it)."""
from __future__ import annotations


class CaseError(ValueError):
    """A malformed or inconsistent case, sweep or command line: one line naming the key and the problem.

    Raised by the input layer (case.py, validation.py, the methods' parameter and case checks,
    sweep.py) before anything is seeded; the CLI prints it and exits with status 2.
    """


class ResultsError(CaseError):
    """A run folder that cannot be read back; the message names the file."""
