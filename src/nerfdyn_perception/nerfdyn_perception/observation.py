"""Multi-view observations and a small approximate-time synchronizer.

Pure module (no rclpy): the model and planner nodes feed it decoded image and label arrays from
their subscriptions and get back one ``MultiViewObservation`` per matched instant. Importable and
testable without a ROS graph.
"""

from __future__ import annotations

import bisect
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nerfdyn_common.calibration import Calibration
from nerfdyn_common.time_jumps import JUMP, LEFTOVER, TimeJumpDetector
from nerfdyn_perception.masks import ROLES, ObjectTable


@dataclass(frozen=True)
class MultiViewObservation:
    """One synchronized multi-view observation.

    Attributes:
        stamp_ns: the observation's time (the latest of its messages' header stamps, ns).
        images: (V, H, W, 3) uint8 RGB.
        labels: (V, H, W) uint8; 0 background, k = ``object_names[k - 1]``.
        projections: (V, 3, 4) float64 camera matrices ``K [R | t]`` (world -> pixels) at (H, W).
        camera_names: (V,) camera names, in view order.
        object_names: (N,) object table names (label k = entry k - 1).
        object_roles: (N,) 'pusher' or 'object' per entry.
        view_stamps_ns: (V,) header stamp of each view's image (equal in the sim; within the slop otherwise).
    """

    stamp_ns: int
    images: np.ndarray
    labels: np.ndarray
    projections: np.ndarray
    camera_names: tuple[str, ...]
    object_names: tuple[str, ...]
    object_roles: tuple[str, ...]
    view_stamps_ns: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        im, lab, P = self.images, self.labels, self.projections
        if im.ndim != 4 or im.shape[-1] != 3 or im.dtype != np.uint8:
            raise ValueError(f'images: expected (V, H, W, 3) uint8, got {im.shape} {im.dtype}')
        if lab.shape != im.shape[:3] or lab.dtype != np.uint8:
            raise ValueError(f'labels: expected {im.shape[:3]} uint8 (like images), got {lab.shape} {lab.dtype}')
        if P.shape != (im.shape[0], 3, 4):
            raise ValueError(f'projections: expected ({im.shape[0]}, 3, 4), got {P.shape}')
        if len(self.camera_names) != im.shape[0]:
            raise ValueError(f'{len(self.camera_names)} camera names for {im.shape[0]} views')
        if len(self.object_names) != len(self.object_roles):
            raise ValueError(f'{len(self.object_names)} object names but {len(self.object_roles)} roles')
        bad = [r for r in self.object_roles if r not in ROLES]
        if bad:
            raise ValueError(f'object roles must be in {ROLES}, got {bad}')
        if self.view_stamps_ns and len(self.view_stamps_ns) != im.shape[0]:
            raise ValueError(f'{len(self.view_stamps_ns)} view stamps for {im.shape[0]} views')

    @property
    def num_views(self) -> int:
        return int(self.images.shape[0])

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height)."""
        return int(self.images.shape[2]), int(self.images.shape[1])

    def mask(self, label: int) -> np.ndarray:
        """(V, H, W) bool mask of label ``label`` (1-based)."""
        return self.labels == label

    def label_of(self, name: str) -> int:
        return self.object_names.index(name) + 1

    @property
    def pusher_label(self) -> int | None:
        return self.object_roles.index('pusher') + 1 if 'pusher' in self.object_roles else None

    def visible_labels(self, min_pixels: int = 1) -> list[int]:
        """Labels with at least ``min_pixels`` pixels in some view, ascending."""
        counts = np.stack([np.bincount(v.reshape(-1), minlength=len(self.object_names) + 1) for v in self.labels])
        return [k for k in range(1, counts.shape[1]) if counts[:, k].max() >= min_pixels]


@dataclass(frozen=True)
class Match:
    """One matched set: ``items[s]`` and ``stamps_ns[s]`` per stream key ``s``."""

    stamp_ns: int                         # the latest stamp of the set
    items: dict[Hashable, Any]
    stamps_ns: dict[Hashable, int]

    @property
    def spread_ns(self) -> int:
        return max(self.stamps_ns.values()) - min(self.stamps_ns.values())


@dataclass
class SyncStats:
    matched: int = 0
    dropped_overflow: int = 0   # pushed out of a full queue before a match
    dropped_late: int = 0       # arrived at or before the last emitted set (output stays monotonic)
    dropped_stale: int = 0      # older than an emitted set in its stream, never to be matched
    duplicates: int = 0         # same stream, same stamp: the newer item replaced the older
    dropped_leftover: int = 0   # in flight from before a time jump back (stamped on the old time line)
    time_jumps: int = 0         # jumps back in time: the queues started afresh

    @property
    def dropped(self) -> int:
        return self.dropped_overflow + self.dropped_late + self.dropped_stale + self.dropped_leftover


class ApproximateTimeSynchronizer:
    """Pairs messages of several streams whose header stamps agree within ``slop_ns``.

    A set (one item per stream) is emitted as soon as its last member arrives, when
    ``max(stamps) - min(stamps) <= slop_ns`` (inclusive). Arrival order does not matter within and
    across streams (each queue is kept sorted by stamp). Among candidate sets containing the new
    item, the one with the smallest spread wins (ties: the latest). After a set is emitted, every
    item at or before its stamps is discarded: emitted stamps strictly increase, and a stream that
    never delivers blocks nothing but itself (each queue holds at most ``queue_size`` items, the
    oldest dropped first). Memory: ``len(streams) * queue_size`` items.

    With ``jump_tolerance_ns``, a stamp older than the newest seen by more than that is a jump back in
    time (a bag looped, a driver restarted): the queues and the "emitted" mark start afresh, counted once
    in ``stats.time_jumps`` (``nerfdyn_common.time_jumps``), instead of every later item being late.

    Usage::

        sync = ApproximateTimeSynchronizer(['cam0', 'cam1'], slop_ns=5_000_000, queue_size=5)
        match = sync.push('cam0', stamp_ns, item)   # Match or None
    """

    def __init__(self, streams: Sequence[Hashable], slop_ns: int, queue_size: int = 5,
                 jump_tolerance_ns: int | None = None):
        if len(streams) == 0 or len(set(streams)) != len(streams):
            raise ValueError(f'streams must be non-empty and unique, got {list(streams)}')
        if int(slop_ns) < 0:
            raise ValueError(f'slop_ns must be >= 0, got {slop_ns}')
        if int(queue_size) < 1:
            raise ValueError(f'queue_size must be >= 1, got {queue_size}')
        self.streams = tuple(streams)
        self.slop_ns = int(slop_ns)
        self.queue_size = int(queue_size)
        self._stamps: dict[Hashable, list[int]] = {s: [] for s in self.streams}   # sorted
        self._items: dict[Hashable, dict[int, Any]] = {s: {} for s in self.streams}
        self._last_emitted: dict[Hashable, int] | None = None
        self.jumps = TimeJumpDetector(self.streams, jump_tolerance_ns) if jump_tolerance_ns is not None else None
        self.stats = SyncStats()

    def queued(self, stream: Hashable) -> int:
        return len(self._stamps[stream])

    def clear(self) -> None:
        for s in self.streams:
            self._stamps[s].clear()
            self._items[s].clear()

    def clock_jumped(self, now_ns: int) -> bool:
        """The clock went back to ``now_ns``: start afresh unless the stamps already did; True if so."""
        if self.jumps is None or not self.jumps.clock_jumped(now_ns):
            return False
        self._restart()
        return True

    def _restart(self) -> None:
        self.clear()
        self._last_emitted = None
        self.stats.time_jumps += 1

    def push(self, stream: Hashable, stamp_ns: int, item: Any) -> Match | None:
        """Add one item; returns the set it completes, if any."""
        if stream not in self._items:
            raise KeyError(f'unknown stream {stream!r} (streams: {list(self.streams)})')
        stamp_ns = int(stamp_ns)
        if self.jumps is not None:
            verdict = self.jumps.check(stream, stamp_ns)
            if verdict == LEFTOVER:
                self.stats.dropped_leftover += 1
                return None
            if verdict == JUMP:
                self._restart()
        if self._last_emitted is not None and stamp_ns <= self._last_emitted[stream]:
            self.stats.dropped_late += 1
            return None
        stamps, items = self._stamps[stream], self._items[stream]
        if stamp_ns in items:
            self.stats.duplicates += 1
        else:
            bisect.insort(stamps, stamp_ns)
            if len(stamps) > self.queue_size:
                oldest = stamps.pop(0)
                self.stats.dropped_overflow += 1
                if oldest == stamp_ns:       # the new item itself is the oldest: it is the one dropped
                    return None
                del items[oldest]
        items[stamp_ns] = item
        chosen = self._best_set(stream, stamp_ns)
        if chosen is None:
            return None
        match = Match(max(chosen.values()), {s: self._items[s][t] for s, t in chosen.items()}, dict(chosen))
        self._consume(chosen)
        self.stats.matched += 1
        return match

    def _best_set(self, stream: Hashable, t: int) -> dict[Hashable, int] | None:
        """The smallest-spread set containing (stream, t); windows [a, a + slop] with a in [t - slop, t]."""
        slop = self.slop_ns
        starts = sorted({x for s in self.streams for x in self._stamps[s] if t - slop <= x <= t})
        best, best_key = None, None
        for a in starts:
            pick = {stream: t}
            for s in self.streams:
                if s == stream:
                    continue
                stamps = self._stamps[s]
                lo, hi = bisect.bisect_left(stamps, a), bisect.bisect_right(stamps, a + slop)
                if lo == hi:
                    break
                pick[s] = min(stamps[lo:hi], key=lambda x: (abs(x - t), -x))
            else:
                spread = max(pick.values()) - min(pick.values())
                key = (spread, -max(pick.values()))
                if best_key is None or key < best_key:
                    best, best_key = pick, key
        return best

    def _consume(self, chosen: dict[Hashable, int]) -> None:
        for s in self.streams:
            stamps, items = self._stamps[s], self._items[s]
            cut = bisect.bisect_right(stamps, chosen[s])
            self.stats.dropped_stale += cut - 1     # the chosen item itself is not a drop
            for x in stamps[:cut]:
                del items[x]
            del stamps[:cut]
        self._last_emitted = dict(chosen)


@dataclass
class ObservationSynchronizer:
    """Assembles ``MultiViewObservation`` s from per-camera image and label arrays.

    Streams: ``('image', cam)`` and ``('labels', cam)`` for each calibrated camera, all paired by header
    stamp (labels carry their source image's header, so in practice each pair has equal stamps).
    Arrays are queued by reference: pass copies if their buffer gets reused (e.g. views into raw
    message bytes from ``image_codec.parse_image_cdr`` stay valid as long as those bytes live).

    Usage::

        obs_sync = ObservationSynchronizer(calibration, table, slop_ns=10_000_000)
        obs = obs_sync.add_image('cam0', stamp_ns, rgb)       # MultiViewObservation or None
        obs = obs_sync.add_labels('cam0', stamp_ns, labels)
    """

    calibration: Calibration
    table: ObjectTable
    slop_ns: int = 10_000_000
    queue_size: int = 5
    jump_tolerance_ns: int | None = None     # see ApproximateTimeSynchronizer
    sync: ApproximateTimeSynchronizer = field(init=False)

    def __post_init__(self) -> None:
        sizes = {(c.width, c.height) for c in self.calibration.cameras}
        if len(sizes) != 1:
            raise ValueError(f'{self.calibration.source}: cameras have different image sizes {sorted(sizes)}; '
                             'a MultiViewObservation needs one (resize the images and scale K first)')
        streams = [(kind, c) for c in self.calibration.names for kind in ('image', 'labels')]
        self.sync = ApproximateTimeSynchronizer(streams, self.slop_ns, self.queue_size, self.jump_tolerance_ns)
        self._projections = self.calibration.projections()

    def add_image(self, camera: str, stamp_ns: int, rgb: np.ndarray) -> MultiViewObservation | None:
        """Add a (H, W, 3) uint8 RGB image of ``camera``."""
        return self._add(('image', camera), stamp_ns, rgb)

    def add_labels(self, camera: str, stamp_ns: int, labels: np.ndarray) -> MultiViewObservation | None:
        """Add a (H, W) uint8 label image of ``camera``."""
        return self._add(('labels', camera), stamp_ns, labels)

    def _add(self, key: tuple[str, str], stamp_ns: int, array: np.ndarray) -> MultiViewObservation | None:
        cam = self.calibration.camera(key[1])
        expected = (cam.height, cam.width, 3) if key[0] == 'image' else (cam.height, cam.width)
        if array.shape != expected:
            raise ValueError(f'{key[0]} of camera {cam.name!r}: shape {array.shape} != calibration {expected}')
        match = self.sync.push(key, stamp_ns, array)
        if match is None:
            return None
        names = self.calibration.names
        return MultiViewObservation(
            stamp_ns=match.stamp_ns,
            images=np.stack([match.items[('image', c)] for c in names]),
            labels=np.stack([match.items[('labels', c)] for c in names]),
            projections=self._projections.copy(),
            camera_names=names,
            object_names=self.table.names,
            object_roles=self.table.roles,
            view_stamps_ns=tuple(match.stamps_ns[('image', c)] for c in names),
        )
