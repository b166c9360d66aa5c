"""The latest crop of each map object, in memory only and bounded (the map page shows it).

The store keeps no images (a privacy decision: crops are pictures of someone's home). For the
map page the daemon keeps, per instance, the JPEG crop of the view that won its latest result —
face-blurred when `[cloud.privacy] blur_faces` is on, the same bytes the public cloud would get —
in a bounded least-recently-stored cache: at most `max_objects` crops, `max_total_bytes` in all,
none over `max_crop_bytes`. Nothing is written to disk, so a restart forgets them; a removed
instance's crop is dropped with it. Served only behind the bearer token (`GET
/map/objects/{id}/crop`, docs/map.md).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

JPEG_MAGIC = b"\xff\xd8\xff"


@dataclass(frozen=True)
class Crop:
    instance_id: int
    jpeg: bytes
    request_id: str
    view_index: int
    stamp: float
    faces_blurred: int


class CropCache:
    """Thread-safe: the daemon's loop writes, the HTTP handlers read."""

    def __init__(
        self,
        max_objects: int = 256,
        max_total_bytes: int = 16 * 1024 * 1024,
        max_crop_bytes: int = 256 * 1024,
    ) -> None:
        if max_objects < 0 or max_total_bytes < 0 or max_crop_bytes < 0:
            raise ValueError("crop cache bounds must be >= 0")
        self.max_objects, self.max_total_bytes = max_objects, max_total_bytes
        self.max_crop_bytes = max_crop_bytes
        self._lock = threading.Lock()
        self._crops: OrderedDict[int, Crop] = OrderedDict()
        self._bytes = 0
        self.refused = 0  # crops not kept: not a JPEG, or over max_crop_bytes
        self.evicted = 0

    def put(self, crop: Crop) -> bool:
        """Keep `crop` as its instance's latest (evicting the oldest beyond the bounds); False
        (and counted) when it is not a JPEG or too large, or the cache is off (0 objects)."""
        size = len(crop.jpeg)
        if not crop.jpeg.startswith(JPEG_MAGIC) or size > self.max_crop_bytes:
            with self._lock:
                self.refused += 1
            return False
        if self.max_objects == 0 or size > self.max_total_bytes:
            return False
        with self._lock:
            old = self._crops.pop(crop.instance_id, None)
            if old is not None:
                self._bytes -= len(old.jpeg)
            self._crops[crop.instance_id] = crop
            self._bytes += size
            while len(self._crops) > self.max_objects or self._bytes > self.max_total_bytes:
                _, gone = self._crops.popitem(last=False)
                self._bytes -= len(gone.jpeg)
                self.evicted += 1
        return True

    def get(self, instance_id: int) -> Crop | None:
        with self._lock:
            return self._crops.get(instance_id)

    def drop(self, instance_id: int | None = None) -> None:
        """Forget one instance's crop (all when None)."""
        with self._lock:
            if instance_id is None:
                self._crops.clear()
                self._bytes = 0
            elif (gone := self._crops.pop(instance_id, None)) is not None:
                self._bytes -= len(gone.jpeg)

    def __len__(self) -> int:
        with self._lock:
            return len(self._crops)

    @property
    def total_bytes(self) -> int:
        with self._lock:
            return self._bytes
