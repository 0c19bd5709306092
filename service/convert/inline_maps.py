"""The inline-map cache: planners send the same inline map every cycle, so it is validated once, by content.

Bounded in bytes (the point arrays, the segment index each map caches, and a per-entry overhead), not in entries:
40 distinct 15 MB maps in an entry-bounded LRU took the process from 620 to 1,162 MB (issue 11). Thread-safe,
since conversion runs in a thread pool.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable
from typing import Any

import numpy as np

from model.trajectory.serving import MapPolylines

ENTRY_OVERHEAD_BYTES = 4096  # Python objects of one entry (key, MapPolylines, index, KD-tree nodes), roughly
POLYLINE_OVERHEAD_BYTES = 200  # one numpy array object per polyline


def map_nbytes(polylines: MapPolylines, index: Any = None) -> int:
    """Bytes held by one cached map: its point arrays, the arrays of its segment index (the KD-tree counted as
    twice its centres) and the Python objects around them."""
    size = ENTRY_OVERHEAD_BYTES + sum(int(p.nbytes) + POLYLINE_OVERHEAD_BYTES for p in polylines.polylines)
    size += 8 * len(polylines.types)
    if index is not None:
        arrays = [v for v in vars(index).values() if isinstance(v, np.ndarray)]
        size += sum(int(a.nbytes) for a in arrays) + 2 * int(getattr(index, "centres", np.zeros(0)).nbytes)
    return size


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

    def put(self, key: Hashable, polylines: MapPolylines, index: Any = None) -> None:
        """Keep `polylines` (and the segment `index` it caches) under `key`, evicting the least recently used."""
        size = map_nbytes(polylines, index)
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
