"""The inline-map cache: planners send the same inline map every cycle, so it is validated once, by content.

Bounded in bytes (the arrays it holds), not in entries: 40 distinct 15 MB maps in an entry-bounded LRU took the
process from 620 to 1,162 MB (issue 11). Thread-safe, since conversion runs in a thread pool.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable

from model.trajectory.serving import MapPolylines


def map_nbytes(polylines: MapPolylines) -> int:
    """Bytes held by the arrays of `polylines` (points, plus 8 per type)."""
    return sum(int(p.nbytes) for p in polylines.polylines) + 8 * len(polylines.types)


class InlineMapCache:
    """LRU of validated inline maps whose arrays together hold at most `max_bytes`."""

    def __init__(self, max_bytes: int):
        self.max_bytes = max_bytes
        self.nbytes = 0
        self._entries: OrderedDict[Hashable, tuple[MapPolylines, int]] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, key: Hashable) -> MapPolylines | None:
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                return None
            self._entries.move_to_end(key)
            return entry[0]

    def put(self, key: Hashable, polylines: MapPolylines) -> None:
        size = map_nbytes(polylines)
        if size > self.max_bytes:
            return  # larger than the whole cache: validated again next time
        with self._lock:
            if key in self._entries:
                self.nbytes -= self._entries.pop(key)[1]
            self._entries[key] = (polylines, size)
            self.nbytes += size
            while self.nbytes > self.max_bytes:
                _, (_, dropped) = self._entries.popitem(last=False)
                self.nbytes -= dropped
