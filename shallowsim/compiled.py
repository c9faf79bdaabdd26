"""numba's `njit` and `prange` for the project's compiled loops, with numba's disk cache made safe for
several processes compiling at once.

numba (0.68) saves a cache entry by reading the function's index file, choosing a data file name from
it and writing both, with no lock: two processes compiling two signatures of one function at the same
time both take `name.1.nbc`, and the index can end up pointing one signature at the other's machine
code. The next process that loads it crashes (numba issue #4807). Seen here: after `make test`'s two
workers compiled on a fresh cache, seeding `thacker_planar` with NVM segfaulted in
`nvm.geometry._cells` until the cache was deleted. Sweeps run cases in parallel processes too.

So every module with compiled code imports njit from here, and the first import puts an advisory
lock (fcntl.flock, on a file beside each index) round numba's save (exclusive) and load (shared) of
a cache entry. Where flock is missing (Windows) or the lock file cannot be opened, numba runs as it is.
"""
from __future__ import annotations

import contextlib
import os

from numba import njit, prange
from numba.core import caching

try:
    import fcntl
except ImportError:   # not POSIX: no lock
    fcntl = None

__all__ = ["njit", "prange", "install_cache_lock"]


@contextlib.contextmanager
def cache_lock(index_path: str, exclusive: bool):
    """Hold the lock of one cache index (a shared one for readers) for the block."""
    if fcntl is None or index_path is None:   # no flock, or a numba whose cache file names no index
        yield
        return
    try:
        handle = os.open(index_path + ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:   # a read-only cache folder: numba then only loads from it
        yield
        return
    try:
        fcntl.flock(handle, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        yield
    finally:
        os.close(handle)   # closing releases the lock


def install_cache_lock() -> None:
    """Wrap numba's IndexDataCacheFile.save and .load in cache_lock (once; the originals stay as
    `shallowsim_unlocked`)."""
    cache_file = caching.IndexDataCacheFile
    if hasattr(cache_file, "shallowsim_unlocked"):
        return
    save, load = cache_file.save, cache_file.load

    def locked_save(self, key, data):
        with cache_lock(getattr(self, "_index_path", None), exclusive=True):
            return save(self, key, data)

    def locked_load(self, key):
        with cache_lock(getattr(self, "_index_path", None), exclusive=False):
            return load(self, key)

    cache_file.shallowsim_unlocked = (save, load)
    cache_file.save, cache_file.load = locked_save, locked_load


install_cache_lock()
