"""Color-threshold object masks: an object table (YAML) -> one label image per view.

Pure module (numpy + OpenCV, no rclpy). Label k of a pixel = the k-th entry of the object table
(1-based; 0 = background); the pusher is an entry like any other, with role ``pusher``.

Object table YAML (``data/object_table.yaml`` is the default, matching the sim palette)::

    objects:
      - name: red                 # unique; matches the sim's color names
        role: pusher              # 'pusher' or 'object'
        hsv:                      # one or more boxes in OpenCV 8-bit HSV: H 0..179 (= degrees / 2), S, V 0..255
          - {h: [173, 7], s: [90, 255], v: [40, 255]}     # h lo > hi wraps around 0 (red)
        min_area: 0               # optional: drop connected components smaller than this (pixels, per view)
        rgb: [0.9, 0.09, 0.09]    # optional nominal color in [0, 1] (for visualization only)

Semantics: a pixel takes the label of the *first* entry (table order) one of whose boxes contains
its HSV value (all bounds inclusive). Then a median filter (``MaskConfig.median_kernel``; by default
3x3 on camera-sized images, off on small ones) is applied to each label image: a rank filter that
removes isolated pixels, one-pixel holes and one-pixel lines (e.g. blended edges between two colors)
and, unlike erode/dilate on a label image, only ever outputs a label present in the neighbourhood.
Finally ``min_area`` removes small components.

Speed: RGB -> HSV conversion alone costs ~1 ms per 640x480 frame on one core here, so ``Masker``
classifies each possible 24-bit color once into a 16 MiB lookup table (~0.7 s at start-up) and labels
an image with one gather per pixel; ``labels_reference`` is the same classification computed through
``cv2.cvtColor`` (used to check the table and by ``hsv_tool``).
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

HUE_MAX = 179            # OpenCV 8-bit hue: 0..179 (degrees / 2)
SV_MAX = 255
ROLES = ('pusher', 'object')
MAX_ENTRIES = 255        # labels are uint8
COLOR_ORDERS = ('rgb', 'bgr')
_ENTRY_KEYS = {'name', 'role', 'hsv', 'min_area', 'rgb'}
_RANGE_KEYS = {'h', 's', 'v'}


class TableError(ValueError):
    """An invalid object table; the message names the file, the entry and the field."""


def default_object_table_path() -> Path:
    """The packaged default table (the sim palette: pusher red first, then the 9 object hues)."""
    return Path(__file__).resolve().parent / 'data' / 'object_table.yaml'


@dataclass(frozen=True)
class HsvRange:
    """An inclusive box in OpenCV 8-bit HSV; ``h[0] > h[1]`` wraps around hue 0."""

    h: tuple[int, int]
    s: tuple[int, int] = (0, SV_MAX)
    v: tuple[int, int] = (0, SV_MAX)

    @property
    def wraps(self) -> bool:
        return self.h[0] > self.h[1]

    def hue_set(self) -> np.ndarray:
        """(180,) bool: the hues this range covers."""
        hues = np.arange(HUE_MAX + 1)
        lo, hi = self.h
        return (hues >= lo) | (hues <= hi) if self.wraps else (hues >= lo) & (hues <= hi)

    def contains(self, hsv: np.ndarray) -> np.ndarray:
        """(...,) bool mask of an (..., 3) uint8 HSV array."""
        hsv = np.asarray(hsv)
        h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
        in_h = (h >= self.h[0]) | (h <= self.h[1]) if self.wraps else (h >= self.h[0]) & (h <= self.h[1])
        return in_h & (s >= self.s[0]) & (s <= self.s[1]) & (v >= self.v[0]) & (v <= self.v[1])

    def mask(self, hsv_image: np.ndarray) -> np.ndarray:
        """(H, W) uint8 0/255 mask of an (H, W, 3) uint8 HSV image (cv2.inRange; two halves when wrapping)."""
        lo_s, hi_s = self.s
        lo_v, hi_v = self.v
        if not self.wraps:
            return cv2.inRange(hsv_image, (self.h[0], lo_s, lo_v), (self.h[1], hi_s, hi_v))
        upper = cv2.inRange(hsv_image, (self.h[0], lo_s, lo_v), (HUE_MAX, hi_s, hi_v))
        lower = cv2.inRange(hsv_image, (0, lo_s, lo_v), (self.h[1], hi_s, hi_v))
        return cv2.bitwise_or(upper, lower)

    def intersects(self, other: HsvRange) -> bool:
        def overlap(a: tuple[int, int], b: tuple[int, int]) -> bool:
            return a[0] <= b[1] and b[0] <= a[1]

        return bool((self.hue_set() & other.hue_set()).any()) and overlap(self.s, other.s) and overlap(self.v, other.v)

    def to_dict(self) -> dict:
        return {'h': list(self.h), 's': list(self.s), 'v': list(self.v)}


@dataclass(frozen=True)
class ObjectEntry:
    """One row of the object table (label = its 1-based position in the table)."""

    name: str
    role: str
    ranges: tuple[HsvRange, ...]
    min_area: int = 0
    rgb: tuple[float, float, float] | None = None

    def to_dict(self) -> dict:
        d: dict[str, Any] = {'name': self.name, 'role': self.role, 'hsv': [r.to_dict() for r in self.ranges],
                             'min_area': self.min_area}
        if self.rgb is not None:
            d['rgb'] = list(self.rgb)
        return d


@dataclass(frozen=True)
class ObjectTable:
    """The object table: ``entries[k - 1]`` is label k."""

    entries: tuple[ObjectEntry, ...]
    source: str = '<object table>'

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.entries)

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(e.role for e in self.entries)

    @property
    def num_labels(self) -> int:
        """Number of labels including background (0)."""
        return len(self.entries) + 1

    def label_of(self, name: str) -> int:
        for k, e in enumerate(self.entries, start=1):
            if e.name == name:
                return k
        raise KeyError(f'{name!r} is not in the object table {self.source} (entries: {", ".join(self.names)})')

    @property
    def pusher_label(self) -> int | None:
        """Label of the entry with role ``pusher`` (None if the table has none)."""
        for k, e in enumerate(self.entries, start=1):
            if e.role == 'pusher':
                return k
        return None

    def overlaps(self) -> list[tuple[str, str]]:
        """Pairs of entries with intersecting HSV boxes (the earlier entry wins those pixels)."""
        pairs = []
        for i, a in enumerate(self.entries):
            for b in self.entries[i + 1:]:
                if any(ra.intersects(rb) for ra in a.ranges for rb in b.ranges):
                    pairs.append((a.name, b.name))
        return pairs

    def to_dict(self) -> dict:
        return {'objects': [e.to_dict() for e in self.entries]}

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None)


# ---------------------------------------------------------------------- parsing and validation
def _is_int(x: Any) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


def _parse_bounds(value: Any, hi_max: int, where: str, wrap_ok: bool) -> tuple[int, int]:
    if not isinstance(value, list | tuple) or len(value) != 2 or not all(_is_int(v) for v in value):
        raise TableError(f'{where}: expected [lo, hi] with two integers, got {value!r}')
    lo, hi = int(value[0]), int(value[1])
    for b in (lo, hi):
        if not 0 <= b <= hi_max:
            raise TableError(f'{where}: {b} outside 0..{hi_max}'
                             + (' (OpenCV hue = degrees / 2)' if hi_max == HUE_MAX else ''))
    if lo > hi and not wrap_ok:
        raise TableError(f'{where}: lo {lo} > hi {hi} (only the hue range may wrap around 0)')
    return lo, hi


def _parse_range(d: Any, where: str) -> HsvRange:
    if not isinstance(d, dict):
        raise TableError(f'{where}: expected a mapping {{h: [lo, hi], s: [lo, hi], v: [lo, hi]}}, got {d!r}')
    unknown = set(d) - _RANGE_KEYS
    if unknown:
        raise TableError(f'{where}: unknown key(s) {sorted(unknown)} (allowed: h, s, v)')
    if 'h' not in d:
        raise TableError(f'{where}: missing field \'h\'')
    h = _parse_bounds(d['h'], HUE_MAX, f'{where}.h', wrap_ok=True)
    s = _parse_bounds(d.get('s', [0, SV_MAX]), SV_MAX, f'{where}.s', wrap_ok=False)
    v = _parse_bounds(d.get('v', [0, SV_MAX]), SV_MAX, f'{where}.v', wrap_ok=False)
    return HsvRange(h, s, v)


def _parse_entry(d: Any, index: int, source: str) -> ObjectEntry:
    where = f'{source}: objects[{index}]'
    if not isinstance(d, dict):
        raise TableError(f'{where}: expected a mapping, got {type(d).__name__}')
    name = d.get('name')
    if not isinstance(name, str) or not name.strip():
        raise TableError(f'{where}: field \'name\' must be a non-empty string, got {name!r}')
    where = f'{source}: objects[{index}] ({name!r})'
    unknown = set(d) - _ENTRY_KEYS
    if unknown:
        raise TableError(f'{where}: unknown field(s) {sorted(unknown)} (allowed: {", ".join(sorted(_ENTRY_KEYS))})')
    role = d.get('role')
    if role not in ROLES:
        raise TableError(f'{where}: field \'role\' must be one of {list(ROLES)}, got {role!r}')
    ranges = d.get('hsv')
    if not isinstance(ranges, list) or not ranges:
        raise TableError(f'{where}: field \'hsv\' must be a non-empty list of ranges, got {ranges!r}')
    parsed = tuple(_parse_range(r, f'{where}.hsv[{j}]') for j, r in enumerate(ranges))
    min_area = d.get('min_area', 0)
    if not _is_int(min_area) or min_area < 0:
        raise TableError(f'{where}: field \'min_area\' must be an integer >= 0 (pixels), got {min_area!r}')
    rgb = d.get('rgb')
    if rgb is not None:
        ok = isinstance(rgb, list | tuple) and len(rgb) == 3 and all(
            isinstance(c, int | float) and not isinstance(c, bool) and 0.0 <= c <= 1.0 for c in rgb)
        if not ok:
            raise TableError(f'{where}: field \'rgb\' must be three numbers in [0, 1], got {rgb!r}')
        rgb = tuple(float(c) for c in rgb)
    return ObjectEntry(name, role, parsed, int(min_area), rgb)


def parse_object_table(d: Any, source: str = '<object table>') -> ObjectTable:
    """Validate a parsed YAML document; raises ``TableError`` naming the entry and field."""
    if not isinstance(d, dict) or 'objects' not in d:
        raise TableError(f'{source}: expected a mapping with a list \'objects\'')
    unknown = set(d) - {'objects'}
    if unknown:
        raise TableError(f'{source}: unknown top-level key(s) {sorted(unknown)} (allowed: objects)')
    rows = d['objects']
    if not isinstance(rows, list) or not rows:
        raise TableError(f'{source}: \'objects\' must be a non-empty list')
    if len(rows) > MAX_ENTRIES:
        raise TableError(f'{source}: {len(rows)} entries, at most {MAX_ENTRIES} fit in uint8 labels')
    entries = tuple(_parse_entry(r, i, source) for i, r in enumerate(rows))
    seen: dict[str, int] = {}
    for i, e in enumerate(entries):
        if e.name in seen:
            raise TableError(f'{source}: objects[{i}]: duplicate name {e.name!r} (also objects[{seen[e.name]}])')
        seen[e.name] = i
    pushers = [i for i, e in enumerate(entries) if e.role == 'pusher']
    if len(pushers) > 1:
        raise TableError(f'{source}: objects{pushers}: more than one entry has role \'pusher\'')
    return ObjectTable(entries, source)


def load_object_table(path: str | os.PathLike | None = None) -> ObjectTable:
    """Load and validate a table file (``None`` or ``''``: the packaged default)."""
    path = Path(path) if path else default_object_table_path()
    try:
        text = path.read_text()
    except OSError as exc:
        raise TableError(f'{path}: cannot read object table: {exc.strerror or exc}') from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise TableError(f'{path}: not valid YAML: {exc}') from exc
    return parse_object_table(doc, str(path))


# ---------------------------------------------------------------------- labelling
AUTO_MEDIAN_MIN_SIDE = 240   # 'auto' filters images whose short side is at least this many pixels


@dataclass(frozen=True)
class MaskConfig:
    """Post-processing of the raw threshold labels.

    Attributes:
        median_kernel: side of the median filter on each label image: odd 1..15 (1 = off), or 0 = auto:
            3 for images with a short side >= ``AUTO_MEDIAN_MIN_SIDE`` px (camera-sized), off below. At
            64 x 64 an object spans a few pixels and a 3x3 median erases its corners: on sim frames it
            lowers the mean IoU from 1.0 to ~0.93 (benchmarks/perception/results/mask_iou.json), while at
            640 x 480 it costs ~0.2 % and removes sensor speckle.
    """

    median_kernel: int = 0

    def __post_init__(self) -> None:
        k = self.median_kernel
        if not _is_int(k) or not (k == 0 or (1 <= k <= 15 and k % 2 == 1)):
            raise ValueError(f'median_kernel must be 0 (auto) or an odd integer in 1..15, got {k!r}')

    def kernel_for(self, height: int, width: int) -> int:
        """The median kernel used for an image of this size."""
        if self.median_kernel:
            return self.median_kernel
        return 3 if min(height, width) >= AUTO_MEDIAN_MIN_SIDE else 1


def classify_hsv(hsv: np.ndarray, table: ObjectTable) -> np.ndarray:
    """Raw threshold labels (no post-processing) of an (H, W, 3) uint8 HSV image -> (H, W) uint8.

    Entries are painted last to first, so the first matching entry wins.
    """
    hsv = np.ascontiguousarray(hsv, dtype=np.uint8)
    labels = np.zeros(hsv.shape[:2], dtype=np.uint8)
    for k in range(len(table.entries), 0, -1):
        for r in table.entries[k - 1].ranges:
            labels[r.mask(hsv) > 0] = k
    return labels


def _as_batch(images: np.ndarray) -> tuple[np.ndarray, bool]:
    """(V, H, W, C) view of (H, W, C) or (V, H, W, C) uint8 images (C = 3 or 4)."""
    images = np.asarray(images)
    single = images.ndim == 3
    batch = images[None] if single else images
    if batch.ndim != 4 or batch.shape[-1] not in (3, 4) or batch.dtype != np.uint8:
        raise ValueError(f'expected (H, W, 3|4) or (V, H, W, 3|4) uint8 images, got {images.shape} {images.dtype}')
    return batch, single


def _check_order(order: str) -> None:
    if order not in COLOR_ORDERS:
        raise ValueError(f'order must be one of {COLOR_ORDERS}, got {order!r}')


@dataclass
class Masker:
    """Labels images with an object table (not thread-safe: it reuses scratch buffers).

    Usage::

        masker = Masker(load_object_table())
        labels = masker.labels(images)        # (V, H, W, 3) uint8 RGB -> (V, H, W) uint8
    """

    table: ObjectTable
    config: MaskConfig = field(default_factory=MaskConfig)
    _luts: dict[str, np.ndarray] = field(default_factory=dict, init=False, repr=False)
    _idx: np.ndarray = field(default_factory=lambda: np.empty(0, np.intp), init=False, repr=False)

    def __post_init__(self) -> None:
        self._lut('rgb')   # pay the table build at construction, not on the first frame

    # -- lookup tables
    def _lut(self, order: str) -> np.ndarray:
        """(2**24,) uint8 labels indexed by c0 | c1 << 8 | c2 << 16 (the pixel's bytes in memory order)."""
        if order in self._luts:
            return self._luts[order]
        if order == 'rgb':
            # Every 24-bit color once: the bytes of 0..2**24-1 as little-endian uint32 are [r, g, b, 0].
            colors = np.arange(1 << 24, dtype='<u4').view(np.uint8).reshape(4096, 4096, 4)
            hsv = cv2.cvtColor(colors, cv2.COLOR_RGBA2RGB)
            hsv = cv2.cvtColor(hsv, cv2.COLOR_RGB2HSV)
            lut = classify_hsv(hsv, self.table).reshape(-1)
        else:
            # BGR bytes: index b | g << 8 | r << 16, i.e. the RGB table with its axes swapped.
            lut = np.ascontiguousarray(self._lut('rgb').reshape(256, 256, 256).transpose(2, 1, 0)).reshape(-1)
        self._luts[order] = lut
        return lut

    def raw_labels(self, images: np.ndarray, order: str = 'rgb') -> np.ndarray:
        """Threshold labels before post-processing.

        Args:
            images: (H, W, C) or (V, H, W, C) uint8, C = 3 (rgb/bgr) or 4 (rgba/bgra; alpha ignored).
            order: byte order of the color channels, 'rgb' or 'bgr'.
        Returns:
            (H, W) or (V, H, W) uint8 labels.
        """
        _check_order(order)
        batch, single = _as_batch(images)
        if sys.byteorder != 'little':   # the packed-index trick assumes little-endian uint32
            out = labels_reference(batch, self.table, MaskConfig(1), order)
            return out[0] if single else out
        batch = np.ascontiguousarray(batch)
        lut = self._lut(order)
        v, h, w, c = batch.shape
        out = np.empty((v, h, w), dtype=np.uint8)
        if h * w == 0:
            return out[0] if single else out
        # One view at a time: the index buffer (8 B per pixel) stays cache-sized (4 x 640x480 in one go is
        # ~25 % slower than four single views).
        if self._idx.size != h * w:
            self._idx = np.empty(h * w, dtype=np.intp)
        for i in range(v):
            self._view_labels(batch[i].reshape(-1), c, lut, out[i].reshape(-1))
        return out[0] if single else out

    def _view_labels(self, flat: np.ndarray, c: int, lut: np.ndarray, out: np.ndarray) -> None:
        """Labels of one view's contiguous pixel bytes ``flat`` (n * c,) into ``out`` (n,)."""
        n, idx = out.size, self._idx
        if c == 4:
            np.bitwise_and(flat.view('<u4'), 0xFFFFFF, out=idx)
        else:
            # Overlapping unaligned uint32 reads at 3-byte strides pack each pixel's bytes; the top byte
            # (next pixel's first channel) is masked off. The last pixel would read past the buffer.
            packed = np.ndarray((n - 1,), dtype='<u4', buffer=flat, strides=(3,))
            np.bitwise_and(packed, 0xFFFFFF, out=idx[: n - 1])
            last = flat[-3:].astype(np.intp)
            idx[n - 1] = last[0] | last[1] << 8 | last[2] << 16
        np.take(lut, idx, out=out, mode='wrap')   # indices < 2**24: 'wrap' is the fast path

    def labels(self, images: np.ndarray, order: str = 'rgb') -> np.ndarray:
        """Label images: thresholds, median filter, ``min_area``. Shapes as ``raw_labels``."""
        raw = self.raw_labels(images, order)
        return postprocess(raw, self.table, self.config)


def postprocess(labels: np.ndarray, table: ObjectTable, config: MaskConfig) -> np.ndarray:
    """Median filter and ``min_area`` on (H, W) or (V, H, W) uint8 labels (in place where possible)."""
    batch = labels[None] if labels.ndim == 2 else labels
    k = config.kernel_for(*batch.shape[1:3])
    small = [(lab, e.min_area) for lab, e in enumerate(table.entries, start=1) if e.min_area > 0]
    for v in range(batch.shape[0]):
        if k > 1:
            batch[v] = cv2.medianBlur(batch[v], k)
        for lab, min_area in small:
            _drop_small_components(batch[v], lab, min_area)
    return labels


def _drop_small_components(labels: np.ndarray, label: int, min_area: int) -> None:
    mask = (labels == label).view(np.uint8)
    if not mask.any():
        return
    _n, cc, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    tiny = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < min_area)
    tiny = tiny[tiny > 0]
    if tiny.size:
        labels[np.isin(cc, tiny)] = 0


def labels_reference(images: np.ndarray, table: ObjectTable, config: MaskConfig | None = None,
                     order: str = 'rgb') -> np.ndarray:
    """``Masker.labels`` computed through ``cv2.cvtColor`` per image (slow; the specification)."""
    _check_order(order)
    batch, single = _as_batch(images)
    code = {('rgb', 3): cv2.COLOR_RGB2HSV, ('bgr', 3): cv2.COLOR_BGR2HSV,
            ('rgb', 4): cv2.COLOR_RGB2HSV, ('bgr', 4): cv2.COLOR_BGR2HSV}[(order, batch.shape[-1])]
    out = np.stack([classify_hsv(cv2.cvtColor(np.ascontiguousarray(im), code), table) for im in batch])
    out = postprocess(out, table, config or MaskConfig())
    return out[0] if single else out


def to_hsv(images: np.ndarray, order: str = 'rgb') -> np.ndarray:
    """(..., H, W, 3) uint8 HSV (OpenCV units) of (..., H, W, 3|4) uint8 images."""
    _check_order(order)
    batch, single = _as_batch(images)
    code = cv2.COLOR_RGB2HSV if order == 'rgb' else cv2.COLOR_BGR2HSV
    out = np.stack([cv2.cvtColor(np.ascontiguousarray(im), code) for im in batch])
    return out[0] if single else out


def hue_degrees(h: float) -> float:
    """OpenCV 8-bit hue to degrees."""
    return float(h) * 2.0


def circular_hue_stats(h: np.ndarray) -> tuple[float, float]:
    """(mean, std) of OpenCV hues (0..179) on the circle, in OpenCV units (mean in [0, 180))."""
    h = np.asarray(h, dtype=np.float64).reshape(-1)
    if h.size == 0:
        return math.nan, math.nan
    ang = h * (2.0 * math.pi / 180.0)
    c, s = np.cos(ang).mean(), np.sin(ang).mean()
    mean = (math.atan2(s, c) * 180.0 / (2.0 * math.pi)) % 180.0
    r = min(1.0, math.hypot(c, s))
    std = math.sqrt(-2.0 * math.log(r)) * 180.0 / (2.0 * math.pi) if r > 0 else math.inf
    return mean, std


# ---------------------------------------------------------------------- label images from elsewhere
# Rejection reasons of ``label_problem`` (counter keys next to image_codec's REASONS).
LABEL_VALUES = 'label_values'     # a value that is no entry of the object table
LABEL_SCATTER = 'label_scatter'   # labels that cannot be objects: speckle, or most of the image
LABEL_REASONS = (LABEL_VALUES, LABEL_SCATTER)
MIN_LABEL_COHERENCE = 0.5   # of the labelled pixels, at least this share has a 4-neighbour with the same label
MAX_LABELLED_FRACTION = 0.75


def label_problem(labels: np.ndarray, table: ObjectTable, min_coherence: float = MIN_LABEL_COHERENCE,
                  max_labelled: float = MAX_LABELLED_FRACTION) -> tuple[str, str] | None:
    """Why a (H, W) uint8 label image received from another node cannot be encoded, or None.

    (reason, text): ``LABEL_VALUES`` for values outside 0..len(table.entries); ``LABEL_SCATTER`` when more
    than ``max_labelled`` of the image is labelled, or fewer than ``min_coherence`` of the labelled pixels
    touch a pixel of their own label (an object's mask is a blob: ~1.0 for mask_node's labels; uniform
    noise over n labels gives about 1 - (1 - 1/(n + 1))^4, 0.3 for n = 10). A few ms at 640 x 480.
    """
    top = int(labels.max()) if labels.size else 0
    n = len(table.entries)
    if top > n:
        bad = int(np.count_nonzero(labels > n))
        return LABEL_VALUES, (f'{bad} pixels with labels above {n} (up to {top}); the object table {table.source} '
                              f'has labels 1..{n}')
    fg = labels > 0
    count = int(np.count_nonzero(fg))
    if count == 0:
        return None
    if count > max_labelled * labels.size:
        return LABEL_SCATTER, f'{count / labels.size:.0%} of the image labelled (at most {max_labelled:.0%})'
    same = np.zeros(labels.shape, dtype=bool)
    h_same = labels[:, 1:] == labels[:, :-1]
    v_same = labels[1:, :] == labels[:-1, :]
    same[:, 1:] |= h_same
    same[:, :-1] |= h_same
    same[1:, :] |= v_same
    same[:-1, :] |= v_same
    coherence = np.count_nonzero(same & fg) / count
    if coherence < min_coherence:
        return LABEL_SCATTER, (f'only {coherence:.0%} of the labelled pixels touch their own label (speckle, not '
                               f'objects; at least {min_coherence:.0%})')
    return None
