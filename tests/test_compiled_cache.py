"""numba's disk cache with several processes compiling at once (shallowsim.compiled).

numba's save reads a function's index, picks a data file name from it and writes both: two savers that
read the index before either wrote took the same name, and one signature's entry pointed at the other's
machine code (a segfault at the next load). The race is made certain here by holding each saver, once
it has read the index, until the other has read it too: without the lock both take `name.1.nbc`; with
it the second saver cannot read the index until the first has saved."""
from __future__ import annotations

import threading

from numba.core import caching

from shallowsim import compiled


def _race(tmp_path, save, load):
    """Two savers of one function's cache, each stopped after reading the index until the other has read
    it (or 1 s has passed: the lock keeps the other out); what each signature's entry loads afterwards."""
    files = [caching.IndexDataCacheFile(str(tmp_path), "f-1.py311", ("source", 1)) for _ in range(2)]
    both_read = threading.Barrier(2, timeout=1.0)
    read_index = caching.IndexDataCacheFile._load_index

    def held(self):
        overloads = read_index(self)
        if threading.current_thread().name.startswith("saver"):
            try:
                both_read.wait()
            except threading.BrokenBarrierError:   # the other saver is held by the lock
                pass
        return overloads

    caching.IndexDataCacheFile._load_index = held
    try:
        savers = [threading.Thread(target=save, args=(files[k], f"signature {k}", f"code {k}"), name=f"saver {k}")
                  for k in range(2)]
        for saver in savers:
            saver.start()
        for saver in savers:
            saver.join()
    finally:
        caching.IndexDataCacheFile._load_index = read_index
    return [load(files[0], f"signature {k}") for k in range(2)]


def test_savers_racing_on_one_index_keep_their_own_entries(tmp_path):
    cache_file = caching.IndexDataCacheFile
    assert cache_file.save is not cache_file.shallowsim_unlocked[0]   # installed by importing compiled
    assert _race(tmp_path, cache_file.save, cache_file.load) == ["code 0", "code 1"]


def test_without_the_lock_the_race_loses_an_entry(tmp_path):
    """The same race on numba's own save and load: the scenario the lock is for does go wrong."""
    save, load = caching.IndexDataCacheFile.shallowsim_unlocked
    assert _race(tmp_path, save, load) != ["code 0", "code 1"]


def test_the_lock_is_held_beside_the_index(tmp_path):
    index = str(tmp_path / "f-1.py311.nbi")
    with compiled.cache_lock(index, exclusive=True):
        assert (tmp_path / "f-1.py311.nbi.lock").exists()
    with compiled.cache_lock(None, exclusive=False):   # no index path: nothing to lock, no error
        pass
