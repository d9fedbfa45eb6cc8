"""runtime/heap.py: the start-up heap frozen for a run, and given back after it."""

from __future__ import annotations

import gc

from swarm.runtime.heap import frozen_heap


def test_frozen_heap_hides_what_lives_at_its_start_from_the_collector_until_it_ends():
    before = gc.get_freeze_count()
    kept = [object() for _ in range(10)]
    with frozen_heap():
        assert gc.get_freeze_count() > before  # `kept` and everything else alive now
        made = [[] for _ in range(10)]  # the run's own objects stay collectable
        assert all(gc.is_tracked(item) for item in made)
    assert gc.get_freeze_count() == 0 and kept
