"""Signals that end a run: SIGINT (Ctrl-C), SIGTERM and SIGHUP only set a flag, which the time loop
reads between steps. A KeyboardInterrupt raised at an arbitrary moment lands inside compiled code
(numba then reports `SystemError: ... returned a result with an exception set`) or between a file and
its index; a flag is read where the state and the files are whole.

    with stop_on_signals() as stop:
        ...                       # seeding, the time loop (it checks stop.requested after each step)
    if stop.requested: sys.exit(stop.exit_status)

The same signal again while the first is pending stops the process at once (the run's summary.json
then still says `running`; `shallowsim plot` and `sweep --resume` see that its process is gone). Signals
the user set to be ignored (nohup, background jobs) stay ignored. Handlers can only be installed in
the main thread; elsewhere (a Dask worker's thread) no signal reaches the run anyway.

The bottom floor of the package: it imports nothing of it.
"""
from __future__ import annotations

import os
import signal
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable

STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


@dataclass
class StopRequest:
    """The first stop signal received, if any."""
    signum: int | None = None
    notice: Callable[[int], None] | None = None   # called (in the main thread) when the first signal arrives

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""

    @property
    def exit_status(self) -> int:
        """The shell's status for a process ended by this signal: 130 for SIGINT, 143 for SIGTERM."""
        return 128 + (self.signum or signal.SIGINT)


_active: StopRequest | None = None


@contextmanager
def stop_on_signals(notice: Callable[[int], None] | None = None):
    """Within the block, stop signals set the yielded StopRequest instead of raising; nested blocks
    share the outermost one. The previous handlers come back when the block ends."""
    global _active
    if _active is not None:
        if notice is not None and _active.notice is None:
            _active.notice = notice
        yield _active
        return
    request = StopRequest(notice=notice)
    if threading.current_thread() is not threading.main_thread():
        yield request
        return

    def handler(signum, frame):
        if request.signum is not None:
            if signum == request.signum:   # the same signal twice: the user insists
                os.write(2, f"\n{signal.Signals(signum).name} again: stopping at once\n".encode())
                os._exit(128 + signum)
            return   # another one (a sweep forwarding SIGTERM after the terminal's SIGINT): already stopping
        request.signum = signum
        if request.notice is not None:
            request.notice(signum)

    previous = {}
    for sig in STOP_SIGNALS:
        if signal.getsignal(sig) is signal.SIG_IGN:
            continue
        previous[sig] = signal.signal(sig, handler)
    _active = request
    try:
        yield request
    finally:
        _active = None
        for sig, old in previous.items():
            signal.signal(sig, old)
