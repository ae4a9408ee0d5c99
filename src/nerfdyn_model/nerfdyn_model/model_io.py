"""The ROS-free logic behind ``model_node``: render cameras, rate limiting, stats (the latents layout:
``nerfdyn_common.latents``).

Pure module (numpy + torch, no rclpy), tested by plain pytest (``test/test_model_node.py``). The node
only moves data between its subscriptions, these functions and its publishers.

- :func:`look_at_projection` / :func:`render_camera`: the (3, 4) camera matrix ``K [R | t]`` (OpenCV
  convention, pixel centers at integer coordinates) of the virtual camera the node renders from, or of
  a calibrated camera scaled to the render size.
- :func:`encode` → :class:`EncodedScene`: one observation through ``WorldModel.encode_observation``,
  checked for NaN, with the object names in state order.
- :class:`LatestOnly`: "encode the newest observation at most every 1 / max_rate_hz seconds, drop the
  older ones" as a plain object.
- :class:`ModelStats`: the counters behind ``/diagnostics``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from nerfdyn_common.calibration import Calibration
from nerfdyn_common.status import ERROR, OK, WARN
from nerfdyn_perception.image_codec import REASONS
from nerfdyn_perception.masks import LABEL_REASONS

VIRTUAL = 'virtual'
WORLD_UP = (0.0, 0.0, 1.0)
# The default virtual camera: 62 deg above the table, looking at the middle of the 40 x 40 cm workspace
# from the -y side; every corner of the 40 x 40 x 10 cm box lies inside the 128 x 128 image (tested).
DEFAULT_EYE = (0.0, -0.33, 0.64)
DEFAULT_TARGET = (0.0, 0.0, 0.02)
DEFAULT_FOV_DEG = 45.0
DEFAULT_RENDER_SIZE = (128, 128)          # (width, height)
MAX_RENDER_SIDE = 2048


# Error reasons counted on /diagnostics: the image decoder's (encoding, size, data) and the model's.
NO_OBJECTS = 'no_objects'      # no object has enough label pixels in any view
NON_FINITE = 'non_finite'      # NaN / inf in the encoded latents or centers
ENCODE_FAILED = 'encode_failed'  # any other exception while encoding or rendering
ERROR_REASONS = (*REASONS, *LABEL_REASONS, NO_OBJECTS, NON_FINITE, ENCODE_FAILED)


# ---------------------------------------------------------------------- cameras
def _vec3(value: Sequence[float], what: str) -> np.ndarray:
    v = np.asarray(list(value), dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f'{what}: expected 3 finite numbers [x, y, z] (meters), got {list(value)}')
    return v


def _check_size(width: int, height: int) -> None:
    for name, n in (('width', width), ('height', height)):
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 1 <= n <= MAX_RENDER_SIDE:
            raise ValueError(f'render {name}: expected an integer in 1..{MAX_RENDER_SIDE}, got {n!r}')


def virtual_intrinsics(width: int, height: int, fov_deg: float) -> np.ndarray:
    """(3, 3) K of an ideal pinhole camera with vertical field of view ``fov_deg`` (degrees).

    Square pixels, f = H / (2 tan(fov / 2)); the principal point is the image center in the
    pixel-center convention, ((W - 1) / 2, (H - 1) / 2).
    """
    _check_size(width, height)
    if not (isinstance(fov_deg, int | float) and 1.0 <= fov_deg <= 170.0):
        raise ValueError(f'render field of view: expected 1..170 degrees, got {fov_deg!r}')
    f = height / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def look_at_camera_from_world(eye: Sequence[float], target: Sequence[float],
                              up: Sequence[float] = WORLD_UP) -> np.ndarray:
    """(4, 4) rigid transform world → OpenCV camera (x right, y down, z forward) looking from ``eye`` at ``target``.

    ``up`` (world) points up in the image. When the view direction is (anti)parallel to ``up`` (a camera
    straight above the table), world +y is used as the image's up instead.

    Raises:
        ValueError: non-finite or wrong-length vectors, or ``eye`` == ``target``.
    """
    eye, target, up = _vec3(eye, 'eye'), _vec3(target, 'target'), _vec3(up, 'up')
    forward = target - eye
    dist = float(np.linalg.norm(forward))
    if dist < 1e-6:
        raise ValueError(f'eye {eye.tolist()} and target {target.tolist()} coincide: no view direction')
    z = forward / dist
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6 * max(float(np.linalg.norm(up)), 1e-12):
        x = np.cross(z, (0.0, 1.0, 0.0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])
    T[:3, 3] = -T[:3, :3] @ eye
    return T


def look_at_projection(eye: Sequence[float], target: Sequence[float], fov_deg: float, width: int, height: int,
                       up: Sequence[float] = WORLD_UP) -> np.ndarray:
    """(3, 4) float64 camera matrix ``K [R | t]`` (world → pixels) of a virtual look-at camera.

    Args:
        eye, target: camera position and the point it looks at, meters, world frame.
        fov_deg: vertical field of view, degrees; width, height: image size, pixels.
    """
    return virtual_intrinsics(width, height, fov_deg) @ look_at_camera_from_world(eye, target, up)[:3, :]


@dataclass(frozen=True)
class RenderCamera:
    """The camera ``/nerfdyn/render`` is drawn from.

    Attributes:
        name: 'virtual' or a calibration camera name; frame_id: the render's header frame.
        width, height: image size, pixels; projection: (3, 4) float64 ``K [R | t]`` at that size.
    """

    name: str
    width: int
    height: int
    projection: np.ndarray

    @property
    def frame_id(self) -> str:
        return f'{self.name}_optical_frame'

    def describe(self) -> str:
        return f'{self.name} camera {self.width}x{self.height}'


@dataclass(frozen=True)
class RenderSpec:
    """The render parameters as given (``render_*``); :func:`render_camera` turns them into a camera."""

    camera: str = VIRTUAL
    eye: tuple[float, ...] = DEFAULT_EYE
    target: tuple[float, ...] = DEFAULT_TARGET
    fov_deg: float = DEFAULT_FOV_DEG
    width: int = DEFAULT_RENDER_SIZE[0]
    height: int = DEFAULT_RENDER_SIZE[1]

    def virtual(self) -> RenderCamera:
        """The virtual camera (``camera`` must be 'virtual'); raises ValueError on bad numbers."""
        return RenderCamera(VIRTUAL, int(self.width), int(self.height),
                            look_at_projection(self.eye, self.target, self.fov_deg, self.width, self.height))


def render_camera(spec: RenderSpec, calibration: Calibration | None = None) -> RenderCamera:
    """The render camera: the virtual one, or a calibrated camera with K scaled to ``spec``'s size.

    Raises:
        ValueError: bad virtual-camera numbers, or a camera name the calibration does not have.
    """
    if spec.camera == VIRTUAL:
        return spec.virtual()
    _check_size(spec.width, spec.height)
    if calibration is None:
        raise ValueError(f'render camera {spec.camera!r} needs the calibration')
    if spec.camera not in calibration.names:
        raise ValueError(f"render camera {spec.camera!r} is neither '{VIRTUAL}' nor a camera of "
                         f'{calibration.source} ({", ".join(calibration.names)})')
    cam = calibration.camera(spec.camera).scaled(int(spec.width), int(spec.height))
    return RenderCamera(cam.name, cam.width, cam.height, cam.projection)


def render_to_rgb8(image: torch.Tensor | np.ndarray) -> np.ndarray:
    """(H, W, 3) float rendering in [0, 1] → (H, W, 3) uint8 RGB (clipped; NaN → 0)."""
    img = image.detach().float().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image, np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f'rendering: expected (H, W, 3), got {img.shape}')
    img = np.nan_to_num(img, nan=0.0, posinf=1.0, neginf=0.0)
    return np.ascontiguousarray(np.round(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8))


# ---------------------------------------------------------------------- encoding
@dataclass(frozen=True)
class EncodedScene:
    """One encoded observation, ready to publish.

    Attributes:
        stamp_ns: the observation's stamp; names: (m,) object names in state order (pusher included).
        latents: (m, k) float32; centers: (m, 3) float64 centers of mass, meters, world frame.
        pusher: index of the pusher among the m (-1: not seen); encode_ms: wall time of the encoding.
        state: the ``SceneState`` (for rendering).
    """

    stamp_ns: int
    names: tuple[str, ...]
    latents: np.ndarray
    centers: np.ndarray
    pusher: int
    encode_ms: float
    state: Any


class EncodeError(ValueError):
    """An observation that produced nothing to publish; ``reason`` is one of ``ERROR_REASONS``."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def state_problem(latents: np.ndarray, centers: np.ndarray) -> str | None:
    """What is wrong with an encoded state (None: usable): shapes, or NaN / inf values."""
    if latents.ndim != 2 or centers.shape != (latents.shape[0], 3):
        return f'latents {latents.shape} and centers {centers.shape} do not form (m, k) and (m, 3)'
    bad = [name for name, a in (('latents', latents), ('centers', centers)) if not np.all(np.isfinite(a))]
    if bad:
        rows = sorted(set(np.nonzero(~np.isfinite(latents).all(1) | ~np.isfinite(centers).all(1))[0].tolist()))
        return f'non-finite values in {" and ".join(bad)} (objects {rows})'
    return None


def encode(world_model, obs, min_pixels: int = 3) -> EncodedScene:
    """``world_model.encode_observation(obs)`` with the checks the node needs.

    Args:
        world_model: a ``nerfdyn_model.world_model.WorldModel``.
        obs: a ``nerfdyn_perception.observation.MultiViewObservation`` (any camera size).
        min_pixels: an object needs this many label pixels in some view to be encoded.
    Raises:
        EncodeError: reason ``no_objects`` (nothing visible) or ``non_finite`` (NaN in the state).
    """
    t0 = time.perf_counter()
    try:
        state = world_model.encode_observation(obs, min_pixels=min_pixels)
    except ValueError as exc:
        if 'no object is visible' in str(exc):
            raise EncodeError(NO_OBJECTS, f'no object has >= {min_pixels} label pixels in any view') from None
        raise
    ms = (time.perf_counter() - t0) * 1e3
    latents = state.latents.detach().float().cpu().numpy()
    centers = state.com.detach().double().cpu().numpy()
    problem = state_problem(latents, centers)
    if problem:
        raise EncodeError(NON_FINITE, problem)
    names = tuple(obs.object_names[int(k) - 1] for k in state.labels.tolist())
    return EncodedScene(int(obs.stamp_ns), names, latents, centers, int(state.pusher), ms, state)


# ---------------------------------------------------------------------- rate limiting
@dataclass
class LatestOnly:
    """Hand out the newest offered item, at most once every ``min_interval_s`` seconds; drop the rest.

    ``offer`` replaces a pending item (the replaced one counts as dropped); ``take`` returns the pending
    item when the interval since the last ``take`` that returned something has passed. Nothing queues:
    a slow consumer sees the newest observation, never a backlog.
    """

    min_interval_s: float
    pending: Any = None
    offered: int = 0
    dropped: int = 0
    taken: int = 0
    _last_take_s: float | None = None

    @staticmethod
    def for_rate(max_rate_hz: float) -> LatestOnly:
        if not (max_rate_hz > 0 and math.isfinite(max_rate_hz)):
            raise ValueError(f'max_rate_hz must be > 0, got {max_rate_hz!r}')
        return LatestOnly(1.0 / max_rate_hz)

    def offer(self, item: Any) -> None:
        self.offered += 1
        if self.pending is not None:
            self.dropped += 1
        self.pending = item

    def due_in(self, now_s: float) -> float:
        """Seconds until a pending item may be taken (0: now)."""
        if self._last_take_s is None:
            return 0.0
        return max(0.0, self._last_take_s + self.min_interval_s - now_s)

    def take(self, now_s: float) -> Any:
        """The pending item if one is due, else None."""
        if self.pending is None or self.due_in(now_s) > 0.0:
            return None
        item, self.pending = self.pending, None
        self._last_take_s = now_s
        self.taken += 1
        return item


def should_render(encoding_index: int, every: int) -> bool:
    """Render on encodings 0, every, 2 * every, ... (``every`` >= 1; the first encoding is always rendered)."""
    if every < 1:
        raise ValueError(f'render_every must be >= 1, got {every}')
    return encoding_index % every == 0


# ---------------------------------------------------------------------- diagnostics
@dataclass
class ModelStats:
    """model_node's counters: totals since start plus a window reset at each diagnostics report."""

    observations: int = 0           # synchronized multi-view observations
    encodings: int = 0              # encoded and published
    renders: int = 0
    errors: dict[str, int] = field(default_factory=lambda: dict.fromkeys(ERROR_REASONS, 0))
    last_encode_ms: float | None = None
    last_render_ms: float | None = None
    last_stamp_ns: int | None = None
    last_objects: tuple[str, ...] = ()
    # window
    w_encodings: int = 0
    w_errors: int = 0
    w_failures: int = 0             # of which the model failed (non_finite, encode_failed)
    w_ms_sum: float = 0.0
    w_ms_max: float = 0.0

    def record_observation(self) -> None:
        self.observations += 1

    def record_encoding(self, scene: EncodedScene) -> None:
        self.encodings += 1
        self.last_encode_ms = scene.encode_ms
        self.last_stamp_ns = scene.stamp_ns
        self.last_objects = scene.names
        self.w_encodings += 1
        self.w_ms_sum += scene.encode_ms
        self.w_ms_max = max(self.w_ms_max, scene.encode_ms)

    def record_render(self, ms: float) -> None:
        self.renders += 1
        self.last_render_ms = ms

    def record_error(self, reason: str) -> None:
        self.errors[reason] = self.errors.get(reason, 0) + 1
        self.w_errors += 1
        if reason in (NON_FINITE, ENCODE_FAILED):
            self.w_failures += 1

    @property
    def total_errors(self) -> int:
        return sum(self.errors.values())

    def report(self, period_s: float, dropped: int = 0, extra: dict[str, str] | None = None
               ) -> tuple[int, str, dict[str, str]]:
        """(level, message, key/values) for the window since the last report; resets the window.

        Args:
            dropped: observations dropped by the rate limit so far (``LatestOnly.dropped``).
            extra: more key/values to report (sync counters, configuration).
        """
        rate = self.w_encodings / period_s if period_s > 0 else 0.0
        mean_ms = self.w_ms_sum / self.w_encodings if self.w_encodings else 0.0

        def ms(x: float | None) -> str:
            return f'{x:.1f}' if x is not None else ''

        values = {
            'observations': str(self.observations), 'encodings': str(self.encodings),
            'dropped_observations': str(dropped), 'renders': str(self.renders),
            'errors': str(self.total_errors), **{f'errors_{r}': str(n) for r, n in self.errors.items()},
            'rate_hz': f'{rate:.2f}', 'last_encode_ms': ms(self.last_encode_ms), 'mean_encode_ms': f'{mean_ms:.1f}',
            'max_encode_ms': f'{self.w_ms_max:.1f}', 'last_render_ms': ms(self.last_render_ms),
            'objects_seen': str(len(self.last_objects)), 'objects': ','.join(self.last_objects),
            'last_stamp_ns': str(self.last_stamp_ns if self.last_stamp_ns is not None else ''),
            **(extra or {}),
        }
        if self.w_failures and not self.w_encodings:
            level, message = ERROR, f'the model failed on {self.w_failures} observations and encoded none ' \
                                    f'in {period_s:.1f} s'
        elif self.w_errors:
            level, message = WARN, f'{self.w_errors} inputs rejected or failed in the last {period_s:.1f} s'
        elif self.w_encodings == 0:
            level = WARN
            message = 'no observations yet' if self.observations == 0 else f'no encoding for {period_s:.1f} s'
        else:
            level, message = OK, (f'encoding at {rate:.1f} Hz, {mean_ms:.0f} ms each, '
                                  f'{len(self.last_objects)} objects')
        self.w_encodings = self.w_errors = self.w_failures = 0
        self.w_ms_sum = self.w_ms_max = 0.0
        return level, message, values
