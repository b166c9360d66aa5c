"""MapService: the semantic map + occupancy grids of every map frame, backed by the SQLite store.

Threading (why): a committed observation costs an fsync (synchronous=FULL), milliseconds that must
not stall the event loop. So every write goes through one dedicated writer thread (`executor`,
a single-thread pool: writes are serialised, in arrival order, and SQLite sees one writer). The
async methods (`a*`) submit there; the sync methods may be called from any thread and serialise
on the same write lock. Readers (`instances`, `to_json`, `png`) never touch the database: they
read an in-memory snapshot that the writer swaps in *after* the commit, under a short lock — so an
HTTP poll never waits for an fsync and never sees an observation that is not yet durable.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any, TypeVar

from edge_server.errors import MapError
from edge_server.map import render
from edge_server.map.crops import Crop, CropCache
from edge_server.map.grids import GridLayer
from edge_server.map.hooks import MapMetrics
from edge_server.map.localisation import Pose2D
from edge_server.map.occupancy import OccupancyGrid, Scan
from edge_server.map.semantic import MAX_TEXT, Instance, Observation, build, merge_group
from edge_server.map.store import MapStore, StoredObservation

log = logging.getLogger(__name__)
T = TypeVar("T")
Listener = Callable[[Instance, str], None]
Snapshot = tuple[
    list[str], dict[str, OccupancyGrid], list[Instance], int, dict[str, dict[str, Pose2D]]
]


class MapService:
    """The map of one edge server. `merge_radius_m`: observations within it join an instance."""

    def __init__(
        self,
        store_path: str | Path,
        merge_radius_m: float = 0.5,
        *,
        grid_resolution_m: float = 0.05,
        synchronous: str = "FULL",
        grid_save_every: int = 25,
        shared_frame: str | None = None,
        metrics: Any = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if not 0.0 < merge_radius_m <= 10.0:
            raise MapError(f"merge radius must be in (0, 10] m, got {merge_radius_m}")
        self.merge_radius_m = float(merge_radius_m)
        self.shared_frame = shared_frame
        self._clock = clock
        self._store = MapStore(store_path, synchronous)
        pairs, removed, top = self._store.load()
        self._instances: dict[int, Instance] = build(pairs, removed)
        self._next_id = top + 1
        self.duplicates = 0  # fused requests already stored (a re-send to the site's other edge)
        self.reloads = 0  # rebuilt from the store after another writer committed
        self.grids = GridLayer(self._store, grid_resolution_m, grid_save_every)
        self._frames: list[str] = sorted(
            {i.map_frame for i in self._instances.values()} | set(self.grids.frames())
        )
        self._write_lock = threading.Lock()  # serialises writers (commit order = merge order)
        self._state_lock = threading.Lock()  # guards the in-memory snapshot / grids for readers
        self.revision = 0
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="map-writer")
        self._listeners: list[Listener] = []
        self._robots: dict[str, dict[str, Pose2D]] = {}  # frame -> robot -> last pose (memory)
        # the latest crop per instance, memory only and bounded (crops.py); the daemon fills it
        self.crops = CropCache()
        self._m = MapMetrics(metrics)
        self._m.instances(sum(not i.removed for i in self._instances.values()))
        log.info(
            "map store %s: %d instances, %d observations, %d grids",
            store_path,
            len(self._instances),
            len(pairs),
            len(self.grids.frames()),
        )

    # ---- frames -------------------------------------------------------------------------------
    def frame_for(self, robot_id: str) -> str:
        """The map frame of `robot_id`: its own, unless the service was configured to share one."""
        return self.shared_frame or robot_id

    def frames(self) -> list[str]:
        with self._state_lock:
            return list(self._frames)

    def _touch_frame(self, frame: str) -> None:
        if frame not in self._frames:
            self._frames = sorted([*self._frames, frame])

    # ---- writes -------------------------------------------------------------------------------
    def add_observation(
        self,
        robot_id: str,
        map_frame: str,
        label: str,
        source: int,
        confidence: float,
        xyz: Sequence[float],
        view_index: int,
        request_id: str,
        stamp: float | None = None,
    ) -> tuple[Instance, bool]:
        """Merge and commit one observation; returns (its instance, changed). `changed` is True
        when the instance is new or its label or source changed (worth an RC_MAP message).
        Durable when it returns. Raises MapError for bad input, StorageError if the DB fails.
        `source` is result_t.SOURCE_*, `confidence` in [0, 1], `xyz` metres in `map_frame`,
        `stamp` seconds (default: now)."""
        obs = self._observation(robot_id, map_frame, label, source, confidence, xyz,
                                view_index, request_id, stamp)  # fmt: skip
        return self._commit([obs])

    def add_views(
        self,
        robot_id: str,
        map_frame: str,
        label: str,
        source: int,
        confidence: float,
        views: Sequence[tuple[int, Sequence[float]]],
        request_id: str,
        stamp: float | None = None,
    ) -> tuple[Instance, bool]:
        """One fused result with the per-view positions [(view_index, xyz), ...]: one
        observation per view, all into the instance nearest to their mean position, committed
        atomically. Preferred over per-view `add_observation` calls: one view sees only the near
        side of an object, the mean of the four views cancels that bias before the merge."""
        if not views:
            self._m.rejected()
            raise MapError("add_views needs at least one view")
        group = [self._observation(robot_id, map_frame, label, source, confidence, xyz, vi,
                                   request_id, stamp) for vi, xyz in views]  # fmt: skip
        return self._commit(group, dedupe=True)  # one fused request is stored once

    def _observation(
        self,
        robot_id: str,
        map_frame: str,
        label: str,
        source: int,
        confidence: float,
        xyz: Sequence[float],
        view_index: int,
        request_id: str,
        stamp: float | None,
    ) -> Observation:
        label = str(label)
        if len(label) > MAX_TEXT:  # free text from a public cloud: keep it, shortened
            log.warning("label of %s shortened from %d characters", request_id, len(label))
            label = label[:MAX_TEXT]
        try:
            return Observation(
                str(robot_id), str(map_frame), label, int(source), float(confidence),
                (float(xyz[0]), float(xyz[1]), float(xyz[2])), int(view_index), str(request_id),
                float(self._clock() if stamp is None else stamp),
            )  # fmt: skip
        except (MapError, TypeError, ValueError, IndexError) as e:
            self._m.rejected()
            raise MapError(f"observation rejected: {e}") from e

    def _commit(self, group: list[Observation], dedupe: bool = False) -> tuple[Instance, bool]:
        """Merge and store `group` in one transaction. When another edge of the site committed
        to the same store meanwhile, the in-memory map is rebuilt from the store first (so both
        edges keep one map); with `dedupe`, a request already stored is not stored again."""
        chosen: list[tuple[Instance, bool]] = []

        def choose(loaded: Any, existing: int | None) -> tuple[int, bool]:
            if loaded is not None:
                self._reload(loaded)
            if existing is not None and existing in self._instances:
                chosen.append((self._instances[existing], False))
                return existing, False
            inst, created = merge_group(self._instances, group, self.merge_radius_m, self._next_id)
            chosen.append((inst, created))
            return inst.instance_id, created

        with self._write_lock:
            _id, _new, duplicate = self._store.commit_group(group, choose, dedupe)
            inst, created = chosen[-1]
            if duplicate:
                self.duplicates += 1
                log.info("map: request %s of %s already stored (instance %d): not stored again",
                         group[0].request_id, group[0].robot_id, inst.instance_id)  # fmt: skip
                return inst, False
            before = self._instances.get(inst.instance_id)
            with self._state_lock:
                snapshot = dict(self._instances)
                snapshot[inst.instance_id] = inst
                self._instances = snapshot
                self._touch_frame(group[0].map_frame)
                self.revision += 1
            if created:
                self._next_id += 1
        changed = (
            created or before is None or (before.label, before.source) != (inst.label, inst.source)
        )
        self._m.observation(created, sum(not i.removed for i in snapshot.values()), len(group))
        self._notify(inst, "added" if created else "changed" if changed else "updated")
        return inst, changed

    def _reload(self, loaded: Any) -> None:
        """Another writer (the site's other edge) committed: rebuild the instances from it."""
        pairs, removed, top = loaded
        fresh = build(pairs, removed)
        with self._state_lock:
            self._instances = fresh
            for frame in {i.map_frame for i in fresh.values()}:
                self._touch_frame(frame)
            self.revision += 1
        self._next_id = max(self._next_id, top + 1)
        self.reloads += 1
        log.info("map: store changed by another writer; reloaded %d instances", len(fresh))

    def subscribe(self, listener: Listener) -> None:
        """Call `listener(instance, event)` after every committed change, event one of "added",
        "changed" (label or source), "updated" (more observations), "removed". It runs in the
        writing thread (the map's writer thread for the async methods): hand work to the event
        loop with `loop.call_soon_threadsafe`. A failing listener is logged and ignored."""
        self._listeners.append(listener)

    def _notify(self, inst: Instance, event: str) -> None:
        for fn in self._listeners:
            try:
                fn(inst, event)
            except Exception:
                log.exception("map listener %r failed on %s of instance %d", fn, event,
                              inst.instance_id)  # fmt: skip

    def update_pose(self, robot_id: str, map_frame: str, pose: Pose2D | Any) -> None:
        """Remember the robot's last pose (a `Pose2D` or `pose2d_t`) for the map views; kept
        in memory only. Raises MapError for a non-finite pose."""
        try:
            p = pose if isinstance(pose, Pose2D) else Pose2D.from_lcm(pose)
        except (AttributeError, TypeError, ValueError) as e:
            raise MapError(f"bad pose for {robot_id}: {e}") from e
        if not all(math.isfinite(v) for v in (p.x, p.y, p.theta)):
            raise MapError(f"non-finite pose for {robot_id}: {p}")
        with self._state_lock:
            self._robots.setdefault(map_frame, {})[str(robot_id)[:MAX_TEXT]] = p
            self._touch_frame(map_frame)
            self.revision += 1

    def add_scan(
        self, scan: Scan | Any, map_frame: str | None = None, robot_id: str | None = None
    ) -> int:
        """Integrate a `Scan` or `scan_t` (frame: `map_frame`, else the robot's frame); returns
        beams used. Grids are snapshotted to the store every `grid_save_every` scans. The scan's
        pose becomes the robot's last pose (robot: `robot_id`, else the scan_t header's)."""
        try:
            if not isinstance(scan, Scan):
                robot_id = robot_id or str(scan.header.robot_id)
                frame = map_frame or self.frame_for(robot_id)
                scan = Scan.from_lcm(scan)
            elif map_frame is None:
                raise MapError("add_scan(Scan) needs a map_frame")
            else:
                frame = map_frame
        except MapError:
            self._m.bad_scan()
            raise
        except (AttributeError, TypeError, ValueError) as e:
            self._m.bad_scan()
            raise MapError(f"scan rejected: {e}") from e
        with self._write_lock:
            try:
                used = self.grids.integrate(frame, scan)
            except MapError:
                self._m.bad_scan()
                raise
            with self._state_lock:
                self._touch_frame(frame)
                self.revision += 1
        if robot_id:
            self.update_pose(robot_id, frame, scan.pose)
        self._m.scan()
        return used

    def set_crop(self, crop: Crop) -> bool:
        """Keep `crop` as its live instance's latest (memory only, bounded: crops.py); the
        revision grows so that the page reloads. False when refused or the instance is gone."""
        inst = self._instances.get(crop.instance_id)
        if inst is None or inst.removed or not self.crops.put(crop):
            return False
        with self._state_lock:
            self.revision += 1
        return True

    def save_grids(self) -> None:
        """Snapshot every grid with unsaved scans to the store."""
        with self._write_lock:
            self.grids.save_all()

    def remove(self, instance_id: int) -> bool:
        """Soft-remove one instance (its observations stay in the store); False if not live."""
        with self._write_lock:
            inst = self._instances.get(int(instance_id))
            if inst is None or inst.removed:
                return False
            self._store.set_removed([inst.instance_id])
            gone = replace(inst, removed=True)
            with self._state_lock:
                self._instances = {**self._instances, inst.instance_id: gone}
                self.revision += 1
        self._m.instances(sum(not i.removed for i in self._instances.values()))
        self.crops.drop(gone.instance_id)
        self._notify(gone, "removed")
        return True

    def reset(self, map_frame: str | None = None) -> int:
        """Soft-remove every live instance (of one frame) and clear its grid; returns how many."""
        with self._write_lock:
            ids = [
                i.instance_id
                for i in self._instances.values()
                if not i.removed and (map_frame is None or i.map_frame == map_frame)
            ]
            self._store.set_removed(ids)
            self.grids.reset(map_frame)
            with self._state_lock:
                snap = dict(self._instances)
                for i in ids:
                    snap[i] = replace(snap[i], removed=True)
                self._instances = snap
                self.revision += 1
        self._m.instances(sum(not i.removed for i in self._instances.values()))
        for i in ids:
            self.crops.drop(snap[i].instance_id)
            self._notify(snap[i], "removed")
        return len(ids)

    # ---- reads --------------------------------------------------------------------------------
    def instances(
        self, map_frame: str | None = None, include_removed: bool = False
    ) -> list[Instance]:
        with self._state_lock:
            snap = self._instances
        return [
            i
            for _, i in sorted(snap.items())
            if (include_removed or not i.removed) and map_frame in (None, i.map_frame)
        ]

    def instance(self, instance_id: int) -> Instance | None:
        with self._state_lock:
            return self._instances.get(int(instance_id))

    def observations(self, instance_id: int | None = None) -> list[StoredObservation]:
        """Every stored observation (of one instance), read from the database."""
        return self._store.observations(instance_id)

    def _snapshot(self, map_frame: str | None) -> Snapshot:
        """Frames, grid copies, instances and revision, taken together under the state lock."""
        with self._state_lock:
            frames = [f for f in self._frames if map_frame in (None, f)]
            if map_frame is not None and not frames:
                raise MapError(f"no map frame {map_frame!r}")
            insts, revision = list(self._instances.values()), self.revision
            robots = {f: dict(r) for f, r in self._robots.items()}
        return frames, self.grids.copies(frames), insts, revision, robots

    def to_json(
        self,
        map_frame: str | None = None,
        *,
        with_grid: bool = True,
        with_observations: bool = False,
    ) -> dict[str, Any]:
        """The map as a JSON-ready dict (see render.map_json); `map_frame` selects one frame."""
        frames, grids, insts, revision, robots = self._snapshot(map_frame)
        doc = render.map_json(frames, grids, insts, revision=revision, robots=robots,
                              merge_radius_m=self.merge_radius_m, with_grid=with_grid)  # fmt: skip
        if with_observations:
            by_inst: dict[int, list[dict[str, Any]]] = {}
            for s in self._store.observations():
                by_inst.setdefault(s.instance_id, []).append(render.observation_json(s))
            for fr in doc["frames"]:
                for obj in fr["objects"]:
                    obj["observations"] = by_inst.get(obj["id"], [])
        return doc

    def png(self, map_frame: str | None = None) -> bytes:
        """PNG of one frame (default: the first frame, or an empty map)."""
        frames, grids, insts, _, robots = self._snapshot(map_frame)
        frame = frames[0] if frames else None
        mine = [i for i in insts if i.map_frame == frame]
        title = f"map frame: {frame or '-'}"
        grid = grids.get(frame) if frame else None
        bots = robots.get(frame, {}) if frame else {}
        return render.render_png(grid, mine, title=title, robots=bots)

    def export(self, out_dir: str | Path, map_frame: str | None = None) -> tuple[Path, Path]:
        """Write `map.json` (every frame, with observations) and `map.png` (`map_frame`, else
        the first frame) into `out_dir`, each atomically (temp file + rename)."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        doc = json.dumps(self.to_json(with_observations=True), indent=1, allow_nan=False)
        paths = (out / "map.json", out / "map.png")
        for path, data in zip(paths, (doc.encode(), self.png(map_frame)), strict=True):
            tmp = path.with_suffix(path.suffix + ".tmp")
            tmp.write_bytes(data)
            os.replace(tmp, path)
        return paths

    def integrity_check(self) -> str:
        return self._store.integrity_check()

    # ---- async shell --------------------------------------------------------------------------
    async def call(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run `fn(*args, **kwargs)` on the map's writer thread (off the event loop)."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.executor, functools.partial(fn, *args, **kwargs))

    async def aadd_observation(self, *args: Any, **kwargs: Any) -> tuple[Instance, bool]:
        return await self.call(self.add_observation, *args, **kwargs)

    async def aadd_views(self, *args: Any, **kwargs: Any) -> tuple[Instance, bool]:
        return await self.call(self.add_views, *args, **kwargs)

    async def aadd_scan(self, scan: Scan | Any, map_frame: str | None = None) -> int:
        return await self.call(self.add_scan, scan, map_frame)

    def close(self) -> None:
        """Save grids, stop the writer thread, close the database."""
        self.executor.shutdown(wait=True)
        self.save_grids()
        self._store.close()
