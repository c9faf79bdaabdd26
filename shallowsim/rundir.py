"""A run folder: one run writes into it at a time, and what became of a run found there.

The run that writes into a folder holds `run.lock` there: an exclusive flock on a file that names
it (pid, host, start). A second run finds the lock held and is refused (`FolderBusy`, exit 2); the
lock goes when the process ends, however it ends, so the file a killed run leaves behind is taken
over by the next run, with a warning naming the run that is gone. Where the file system has no
locks, the pid in the file decides.

`run_status` tells `shallowsim plot` and `sweep --resume` whether a run whose summary.json says
`running` still runs, or was left so by a process that is gone (killed, crashed, the machine
restarted).
"""
from __future__ import annotations

import errno
import fcntl
import json
import os
import threading
import time as _time
from dataclasses import dataclass
from pathlib import Path

from .errors import CaseError, FolderBusy
from .machine import process_alive, process_identity

LOCK_NAME = "run.lock"


def describe_owner(owner: dict) -> str:
    where = f" on host {owner['host']}" if owner.get("host") else ""
    since = f", started {owner['since']}" if owner.get("since") else ""
    return f"pid {owner.get('pid', '?')}{where}{since}"


def _read_owner(fd: int) -> dict | None:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 65536).decode("utf-8", "replace")
        owner = json.loads(text) if text.strip() else None
    except (OSError, ValueError):
        return None
    return owner if isinstance(owner, dict) else None


@dataclass
class RunLock:
    folder: Path
    fd: int
    took_over: dict | None = None   # the identity in a lock file left by a run that is gone
    depth: int = 1

    def release(self) -> None:
        """Remove the lock file (if it is still ours) and let the lock go."""
        self.depth -= 1
        if self.depth > 0:
            return
        _held.pop(_key(self.folder), None)
        path = self.folder / LOCK_NAME
        try:
            if os.stat(path).st_ino == os.fstat(self.fd).st_ino:
                os.unlink(path)   # before the lock goes: a run waiting on this inode then sees it is stale
        except OSError:
            pass
        os.close(self.fd)


_held: dict[tuple, RunLock] = {}


def _key(folder: Path) -> tuple:
    return (str(Path(folder).resolve()), threading.get_ident())


def lock_folder(folder: Path, what: str = "--out") -> RunLock:
    """Take the folder's lock (creating the folder); FolderBusy if a live run holds it, CaseError if
    the folder cannot be created or written. The same thread may take it again (nested)."""
    folder = Path(folder)
    held = _held.get(_key(folder))
    if held is not None:
        held.depth += 1
        return held
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CaseError(f"{what} {folder}: cannot create the output folder ({err.strerror})") from None
    path = folder / LOCK_NAME
    me = {**process_identity(), "since": _time.strftime("%Y-%m-%dT%H:%M:%S")}
    for _ in range(10):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise CaseError(f"{what} {folder}: cannot write in the output folder ({err.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = _read_owner(fd)
            os.close(fd)
            raise FolderBusy(f"{what} {folder}: another run is writing there"
                             + (f" ({describe_owner(owner)})" if owner else "")
                             + "; wait for it or choose another folder") from None
        except OSError as err:
            if err.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):
                os.close(fd)
                raise CaseError(f"{what} {folder}: cannot lock the output folder ({err.strerror})") from None
            owner = _read_owner(fd)   # no locks on this file system: the pid in the file decides
            if owner and owner.get("pid") != os.getpid() and process_alive(owner) is not False:
                os.close(fd)
                raise FolderBusy(f"{what} {folder}: another run is writing there ({describe_owner(owner)}); "
                                 "wait for it or choose another folder") from None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:   # the run we waited behind removed its lock file: take the new one
            os.close(fd)
            continue
        previous = _read_owner(fd)
        try:
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, (json.dumps(me) + "\n").encode())
            os.fsync(fd)
        except OSError as err:
            os.close(fd)
            raise CaseError(f"{what} {folder}: cannot write in the output folder ({err.strerror})") from None
        lock = RunLock(folder, fd, previous if previous and previous.get("pid") != me["pid"] else None)
        _held[_key(folder)] = lock
        return lock
    raise FolderBusy(f"{what} {folder}: the lock file keeps changing (several runs starting there at once?)")


def lock_holder(folder: Path) -> dict | None:
    """The identity in the folder's lock file while a live process holds it, else None."""
    path = Path(folder) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _read_owner(fd) or {}
        except OSError:
            owner = _read_owner(fd)
            return owner if owner and process_alive(owner) is not False else None
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def run_status(folder: Path, summary) -> str | None:
    """A line on a run whose summary says `running`: still running, or left so by a process that is gone;
    None for a run that ended (completed, failed, interrupted)."""
    if summary.status != "running":
        return None
    holder = lock_holder(folder)
    owner = holder or {"pid": summary.pid, "host": summary.host, "started": summary.process_started}
    if holder is not None:
        return f"still running ({describe_owner(owner)})"
    alive = process_alive(owner) if owner.get("pid") else False
    if alive is None:
        return f"says running on host {owner.get('host')} (pid {owner.get('pid')}); cannot tell from here whether it still runs"
    if alive:
        return f"still running ({describe_owner(owner)})"
    who = f" (pid {owner['pid']} on host {owner.get('host')})" if owner.get("pid") else ""
    return (f"says running, but its process{who} is gone: it was killed or crashed; "
            f"what it wrote up to its last indexed output is readable")
