"""The errors every layer may raise: the bottom floor of the package (it imports nothing of it)."""
from __future__ import annotations


class CaseError(ValueError):
    """A malformed or inconsistent case, sweep or command line: one line naming the key and the problem.

    Raised by the input layer (case.py, validation.py, the methods' parameter and case checks,
    sweep.py) before anything is seeded; the CLI prints it and exits with status 2.
    """


class ResultsError(CaseError):
    """A run folder that cannot be read back; the message names the file."""


class OutputError(Exception):
    """Writing a run's outputs failed (disk full, file-size limit, the folder removed or replaced, an
    HDF5 error): one line naming the file and the cause. The run stops with status failed (exit 1);
    the indexes list exactly the files that exist and are whole."""


class FolderBusy(CaseError):
    """Another live run writes into the output folder (its lock is held): the CLI exits with status 2."""


def error_cause(err: BaseException) -> str:
    """An exception as the cause in a one-line message: an OSError's own words and file, else its type and text."""
    if isinstance(err, OSError) and err.strerror:
        return err.strerror + (f" ({err.filename})" if err.filename else "")
    return " ".join(f"{type(err).__name__}: {err}".split())
