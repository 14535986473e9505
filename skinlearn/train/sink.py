"""Where Ray workers leave their progress for the driver (:mod:`skinlearn.train.backends`).

A Ray actor of this class runs in a process of its own. It imports nothing, and the workers
send it plain tuples (``dataclasses.astuple`` of a status), so that process starts without
torch: importing torch there took as long as starting Ray itself on a loaded 2-core machine
(docs/cluster.md, "Measured").
"""

from __future__ import annotations

from collections.abc import Hashable


class ProgressSink:
    """Collects ``(task key, status fields)`` until the driver drains them."""

    def __init__(self) -> None:
        self.items: list[tuple[Hashable, tuple[object, ...]]] = []

    def put(self, key: Hashable, fields: tuple[object, ...]) -> None:
        self.items.append((key, fields))

    def drain(self) -> list[tuple[Hashable, tuple[object, ...]]]:
        items, self.items = self.items, []
        return items
