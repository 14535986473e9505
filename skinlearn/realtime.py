"""Keeping real-time loops on time in CPython.

The cyclic garbage collector's full collections walk every live object; with torch, numpy,
mcap and the twin loaded that is tens of ms, which stalled the emulated skin stream by up to
37 ms (measured: ``bench``-style gap test, 40 s). Objects that exist when a loop starts live
for the whole session, so :func:`frozen_heap` moves them out of the collector's sight
(``gc.freeze``); young garbage is still collected.

A real-time loop also chooses *when* the young garbage is collected: with ``between_ticks``
the collector no longer starts on its own (about every fourth tick against the emulated rig,
inside the tick) and the loop calls :func:`collect_young` once a tick has sent its command
and logged, where the pause delays nothing.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def frozen_heap(between_ticks: bool = False) -> Iterator[None]:
    """Collect once, freeze every live object for the block, unfreeze after; with
    ``between_ticks``, no automatic collection in the block (the loop calls
    :func:`collect_young`)."""
    gc.collect()
    gc.freeze()
    automatic = between_ticks and gc.isenabled()
    if automatic:
        gc.disable()
    try:
        yield
    finally:
        if automatic:
            gc.enable()
        gc.unfreeze()


FULL_EVERY = 100
"""Every this many calls, :func:`collect_young` collects generation 2 as well."""


def collect_young() -> None:
    """Collect generations 0 and 1: what was made since the last call (a few hundred objects a
    tick, tens of µs). What survives moves to generation 2, collected every
    :data:`FULL_EVERY` calls: it holds only what was promoted since the freeze (after a 60 s
    run against the emulated rig, 358 objects, none of them garbage)."""
    gc.collect(2 if gc.get_count()[2] >= FULL_EVERY else 1)
