"""What a run knows of the machine it runs on: the memory it may still take, its own identity
(pid, host, when the process started) and whether the process of another run is still alive.

The bottom floor of the package: it imports nothing of it.
"""
from __future__ import annotations

import os
import platform
import resource
from pathlib import Path


def _read(path: str) -> str | None:
    try:
        return Path(path).read_text()
    except OSError:
        return None


def _meminfo_available() -> int | None:
    text = _read("/proc/meminfo")
    if text:
        for line in text.splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    try:   # elsewhere: free pages x page size
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _cgroup_available() -> int | None:
    """What the process's memory cgroup (a container's limit) still allows, if it has one."""
    text = _read("/proc/self/cgroup")
    if not text:
        return None
    for line in text.splitlines():
        number, controllers, where = (line.split(":", 2) + ["", ""])[:3]
        where = where.lstrip("/")
        if number == "0" and not controllers:   # cgroup v2: "0::/path"
            for base in (Path("/sys/fs/cgroup") / where, Path("/sys/fs/cgroup")):
                limit, current = _read(str(base / "memory.max")), _read(str(base / "memory.current"))
                if limit and current and limit.strip() != "max":
                    return max(int(limit) - int(current), 0)
        if "memory" in controllers.split(","):   # cgroup v1; an unset limit reads as about 2^63
            for base in (Path("/sys/fs/cgroup/memory") / where, Path("/sys/fs/cgroup/memory")):
                limit, usage = _read(str(base / "memory.limit_in_bytes")), _read(str(base / "memory.usage_in_bytes"))
                if limit and usage and int(limit) < 2 ** 60:
                    return max(int(limit) - int(usage), 0)
    return None


def _rlimit_available() -> int | None:
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY:
        return None
    status = _read("/proc/self/status") or ""
    used = next((int(line.split()[1]) * 1024 for line in status.splitlines() if line.startswith("VmSize:")), 0)
    return max(soft - used, 0)


def available_memory() -> int | None:
    """Bytes the run may still allocate: the least of the machine's available memory, the container's
    limit and the address-space limit (ulimit -v); None when none of them can be read."""
    known = [v for v in (_meminfo_available(), _cgroup_available(), _rlimit_available()) if v is not None]
    return min(known) if known else None


# --------------------------------------------------------------------------- processes
def _boot_id() -> str:
    return (_read("/proc/sys/kernel/random/boot_id") or "").strip()


def _start_ticks(pid: int) -> str | None:
    """When process `pid` started (clock ticks since boot, /proc/<pid>/stat field 22), None if unknown."""
    text = _read(f"/proc/{pid}/stat")
    if not text:
        return None
    fields = text.rsplit(")", 1)[-1].split()   # the command name in parentheses may hold spaces
    return fields[19] if len(fields) > 19 else None


def process_identity(pid: int | None = None) -> dict:
    """pid, host and a start mark (boot id and start time) that tells this process from a later one
    that reuses its pid."""
    pid = os.getpid() if pid is None else pid
    ticks = _start_ticks(pid)
    return {"pid": pid, "host": platform.node(), "started": f"{_boot_id()}:{ticks}" if ticks else None}


def process_alive(identity: dict) -> bool | None:
    """Whether the process `identity` describes still runs: True, False, or None when it cannot be told
    (another host)."""
    pid, host = identity.get("pid"), identity.get("host")
    if not isinstance(pid, int) or pid <= 0:
        return None
    if host and host != platform.node():
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:   # another user's process of that pid exists
        pass
    except OSError:
        return None
    started = identity.get("started")
    if started:
        now = process_identity(pid)["started"]
        if now is not None and now != started:   # the pid was reused by a later process
            return False
    return True
