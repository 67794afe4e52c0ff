"""The loop process's garbage-collection watch counts what it sees, per generation and per thread."""

from __future__ import annotations

import gc
import threading

from controller.service.gc_watch import GcWatch


def test_counts_collections_per_generation_and_on_the_loop_thread() -> None:
    w = GcWatch().install()
    try:
        w.loop_ident = threading.get_ident()
        gc.collect(0)
        gc.collect(2)
        other = threading.Thread(target=gc.collect, args=(1,))
        other.start()
        other.join()
    finally:
        w.remove()
    d = w.as_dict()
    assert d["collections"][0] >= 1 and d["collections"][1] >= 1 and d["collections"][2] >= 1
    assert d["on_loop_thread"] >= 2  # the two on this thread; the other thread's is not counted as the loop's
    assert d["on_loop_thread"] < sum(d["collections"])
    assert d["max_ms"][2] >= 0.0 and d["total_ms"] >= d["max_ms"][2]
    gc.collect(0)  # removed: no longer counted
    assert w.as_dict()["collections"] == d["collections"]
