"""The calibration YAML (one reader, one writer), the camera class, and the check against camera_info.

Pure module (numpy + PyYAML, no rclpy). ``sim_node`` writes the file with ``write_calibration``; on a real
cell it is written by hand or by a calibration tool. Format::

    frame_id: world
    cameras:
      - name: cam0
        image_topic: /cam0/image_raw
        camera_info_topic: /cam0/camera_info
        width: 640
        height: 480
        K: [fx, 0, cx, 0, fy, cy, 0, 0, 1]      # row-major 3x3, OpenCV pixel-center convention
        world_from_camera:                      # camera optical frame (x right, y down, z forward)
          translation: [x, y, z]                # meters, in frame_id
          rotation: [qx, qy, qz, qw]            # unit quaternion

Every error names the file, the camera and the field, e.g.
``calib.yaml: cameras[2] ('cam2'): K: expected 9 numbers, got 8``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from nerfdyn_common.clean_stop import write_text_atomic
from nerfdyn_common.topics import WORLD_FRAME, camera_info_topic, image_topic

_CAMERA_KEYS = {'name', 'image_topic', 'camera_info_topic', 'width', 'height', 'K', 'world_from_camera'}
_POSE_KEYS = {'translation', 'rotation'}
# ROS 2 topic names: tokens of [A-Za-z0-9_] separated by '/', optionally absolute or '~'-prefixed.
_TOPIC_RE = re.compile(r'^(~/|/)?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$')
QUATERNION_NORM_TOL = 1e-3   # looser norms are typing errors (wrong order, Euler angles), not rounding
MAX_IMAGE_SIDE = 16384


class CalibrationError(ValueError):
    """An invalid calibration file; the message names the file, camera and field."""


class CameraInfoMismatch(CalibrationError):
    """A live camera_info disagrees with the calibration (size, K or distortion)."""


@dataclass(frozen=True)
class PinholeCamera:
    """One calibrated, ideal (undistorted) pinhole camera: the only camera class of the project.

    Attributes:
        name: camera name, e.g. ``cam0``.
        width, height: image size in pixels.
        K: (3, 3) intrinsics (pixel-center convention: pixel (u, v) covers [u - 0.5, u + 0.5]).
        world_from_camera: (4, 4) rigid transform, OpenCV camera frame to ``frame_id``.
        image_topic, camera_info_topic: where its driver publishes ('' = the cell's names for ``name``).
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    world_from_camera: np.ndarray
    image_topic: str = ''
    camera_info_topic: str = ''

    def __post_init__(self) -> None:
        # frozen: the defaults are filled in once, here
        if not self.image_topic:
            object.__setattr__(self, 'image_topic', image_topic(self.name))
        if not self.camera_info_topic:
            object.__setattr__(self, 'camera_info_topic', camera_info_topic(self.name))

    def renamed(self, name: str) -> PinholeCamera:
        """The same camera under another name, on that name's default topics."""
        return PinholeCamera(name, self.width, self.height, self.K.copy(), self.world_from_camera.copy())

    @property
    def camera_from_world(self) -> np.ndarray:
        """(4, 4) inverse of ``world_from_camera``."""
        return invert_rigid(self.world_from_camera)

    @property
    def projection(self) -> np.ndarray:
        """(3, 4) camera matrix ``P = K [R | t]`` with (R, t) = camera_from_world."""
        return self.K @ self.camera_from_world[:3, :]

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world points -> (N, 2) pixels (u = column, v = row) and (N,) camera-frame depth."""
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        cam = pts @ self.camera_from_world[:3, :3].T + self.camera_from_world[:3, 3]
        uvw = cam @ self.K.T
        with np.errstate(divide='ignore', invalid='ignore'):
            uv = uvw[:, :2] / uvw[:, 2:3]
        return uv, cam[:, 2]

    def scaled(self, width: int, height: int) -> PinholeCamera:
        """The same camera resized to ``width`` x ``height`` (K scaled about the continuous pixel grid)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        # Pixel-center convention: scale the continuous coordinate (index + 0.5), then shift back.
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return PinholeCamera(self.name, int(width), int(height), K, self.world_from_camera.copy(),
                             self.image_topic, self.camera_info_topic)


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of a (4, 4) rigid transform."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """(x, y, z, w) unit quaternion of a (3, 3) rotation matrix (w >= 0)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, (R[k, j] - R[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def matrix_from_quaternion(q) -> np.ndarray:
    """(3, 3) rotation matrix of an (x, y, z, w) quaternion (normalized first)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


@dataclass(frozen=True)
class Calibration:
    """All cameras of the cell (view order = file order)."""

    frame_id: str
    cameras: tuple[PinholeCamera, ...]
    source: str = '<calibration>'

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def camera(self, name: str) -> PinholeCamera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(f'no camera {name!r} in {self.source} (cameras: {", ".join(self.names)})')

    def projections(self) -> np.ndarray:
        """(V, 3, 4) camera matrices in view order."""
        return np.stack([c.projection for c in self.cameras])


# ---------------------------------------------------------------------- parsing
def _number_list(value: Any, n: int, where: str) -> np.ndarray:
    if not isinstance(value, list | tuple):
        raise CalibrationError(f'{where}: expected a list of {n} numbers, got {type(value).__name__}')
    if len(value) != n:
        raise CalibrationError(f'{where}: expected {n} numbers, got {len(value)}')
    for i, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise CalibrationError(f'{where}[{i}]: expected a number, got {x!r}')
        if not math.isfinite(x):
            raise CalibrationError(f'{where}[{i}]: not finite ({x!r})')
    return np.asarray(value, dtype=np.float64)


def _positive_int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_IMAGE_SIDE:
        raise CalibrationError(f'{where}: expected an integer in 1..{MAX_IMAGE_SIDE}, got {value!r}')
    return int(value)


def _topic(value: Any, where: str) -> str:
    if not isinstance(value, str) or not _TOPIC_RE.match(value):
        raise CalibrationError(f'{where}: not a valid ROS topic name: {value!r}')
    return value


def _parse_K(value: Any, width: int, height: int, where: str) -> np.ndarray:
    K = _number_list(value, 9, where).reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CalibrationError(f'{where}: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}')
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise CalibrationError(f'{where}: expected row-major [fx, s, cx, 0, fy, cy, 0, 0, 1], got {list(value)}')
    cx, cy = K[0, 2], K[1, 2]
    if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
        raise CalibrationError(f'{where}: principal point ({cx}, {cy}) outside the {width}x{height} image '
                               '(K of another resolution?)')
    return K


def _parse_pose(value: Any, where: str) -> np.ndarray:
    if not isinstance(value, dict):
        raise CalibrationError(f'{where}: expected a mapping with translation and rotation')
    unknown = set(value) - _POSE_KEYS
    if unknown:
        raise CalibrationError(f'{where}: unknown field(s) {sorted(unknown)} (allowed: rotation, translation)')
    for key in ('translation', 'rotation'):
        if key not in value:
            raise CalibrationError(f'{where}.{key}: missing')
    t = _number_list(value['translation'], 3, f'{where}.translation')
    q = _number_list(value['rotation'], 4, f'{where}.rotation')
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise CalibrationError(f'{where}.rotation: quaternion [qx, qy, qz, qw] must have unit norm, got {norm:.6g}')
    T = np.eye(4)
    T[:3, :3] = matrix_from_quaternion(q / norm)
    T[:3, 3] = t
    return T


def _parse_camera(d: Any, index: int, source: str) -> PinholeCamera:
    where = f'{source}: cameras[{index}]'
    if not isinstance(d, dict):
        raise CalibrationError(f'{where}: expected a mapping, got {type(d).__name__}')
    name = d.get('name')
    if not isinstance(name, str) or not re.match(r'^[A-Za-z_][A-Za-z0-9_]*$', name):
        raise CalibrationError(f'{where}: name: expected an identifier like cam0, got {name!r}')
    where = f'{source}: cameras[{index}] ({name!r})'
    unknown = set(d) - _CAMERA_KEYS
    if unknown:
        raise CalibrationError(f'{where}: unknown field(s) {sorted(unknown)}')
    missing = [k for k in ('image_topic', 'camera_info_topic', 'width', 'height', 'K', 'world_from_camera')
               if k not in d]
    if missing:
        raise CalibrationError(f'{where}: missing field(s) {missing}')
    width = _positive_int(d['width'], f'{where}: width')
    height = _positive_int(d['height'], f'{where}: height')
    return PinholeCamera(
        name=name,
        image_topic=_topic(d['image_topic'], f'{where}: image_topic'),
        camera_info_topic=_topic(d['camera_info_topic'], f'{where}: camera_info_topic'),
        width=width, height=height,
        K=_parse_K(d['K'], width, height, f'{where}: K'),
        world_from_camera=_parse_pose(d['world_from_camera'], f'{where}: world_from_camera'),
    )


def parse_calibration(d: Any, source: str = '<calibration>') -> Calibration:
    """Validate a parsed calibration document; raises ``CalibrationError``."""
    if not isinstance(d, dict):
        raise CalibrationError(f'{source}: expected a mapping with frame_id and cameras')
    frame_id = d.get('frame_id')
    if not isinstance(frame_id, str) or not frame_id:
        raise CalibrationError(f'{source}: frame_id: expected a non-empty string, got {frame_id!r}')
    unknown = set(d) - {'frame_id', 'cameras'}
    if unknown:
        raise CalibrationError(f'{source}: unknown top-level key(s) {sorted(unknown)}')
    rows = d.get('cameras')
    if not isinstance(rows, list) or not rows:
        raise CalibrationError(f'{source}: cameras: expected a non-empty list')
    cameras = tuple(_parse_camera(r, i, source) for i, r in enumerate(rows))
    for field in ('name', 'image_topic', 'camera_info_topic'):
        seen: dict[str, int] = {}
        for i, c in enumerate(cameras):
            value = getattr(c, field)
            if value in seen:
                raise CalibrationError(f'{source}: cameras[{i}] ({c.name!r}): {field}: {value!r} already used by '
                                       f'cameras[{seen[value]}]')
            seen[value] = i
    return Calibration(frame_id, cameras, source)


def load_calibration(path: str | os.PathLike) -> Calibration:
    """Load and validate a calibration file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise CalibrationError(f'{path}: cannot read calibration: {exc.strerror or exc}') from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CalibrationError(f'{path}: not valid YAML: {exc}') from exc
    return parse_calibration(doc, str(path))


def default_calibration_path() -> Path:
    """``$ROS_HOME/nerfdyn/calibration.yaml`` (where sim_node writes it; ROS_HOME defaults to ~/.ros)."""
    ros_home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    return Path(ros_home) / 'nerfdyn' / 'calibration.yaml'


# ---------------------------------------------------------------------- writing
def calibration_dict(cameras: Sequence[PinholeCamera], frame_id: str = WORLD_FRAME) -> dict:
    """The calibration document of ``cameras`` (what ``parse_calibration`` reads back)."""
    entries = []
    for c in cameras:
        T = c.world_from_camera
        entries.append({
            'name': c.name,
            'image_topic': c.image_topic,
            'camera_info_topic': c.camera_info_topic,
            'width': int(c.width),
            'height': int(c.height),
            'K': [float(v) for v in c.K.reshape(-1)],
            'world_from_camera': {
                'translation': [float(v) for v in T[:3, 3]],
                'rotation': [float(v) for v in quaternion_from_matrix(T[:3, :3])],
            },
        })
    return {'frame_id': frame_id, 'cameras': entries}


def calibration_yaml(cameras: Sequence[PinholeCamera], frame_id: str = WORLD_FRAME) -> str:
    return yaml.safe_dump(calibration_dict(cameras, frame_id), sort_keys=False)


def write_calibration(path: str | os.PathLike, cameras: Sequence[PinholeCamera], frame_id: str = WORLD_FRAME) -> Path:
    """Write atomically (readers never see a half-written file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text_atomic(path, calibration_yaml(cameras, frame_id))


# ---------------------------------------------------------------------- live camera_info
def camera_info_problems(camera: PinholeCamera, width: int, height: int, k: Sequence[float],
                         d: Sequence[float] = (), k_tolerance: float = 1e-3) -> list[str]:
    """What disagrees between the calibration and a camera_info's fields (empty list: consistent).

    Args:
        width, height: camera_info.width / height.
        k: camera_info.k (9 numbers, row-major).
        d: camera_info.d (distortion); non-zero coefficients are a problem: the model assumes
            rectified images (subscribe the driver's ``image_rect`` topic instead).
        k_tolerance: largest accepted absolute difference per K element (pixels).
    """
    problems = []
    if (int(width), int(height)) != (camera.width, camera.height):
        problems.append(f'size {int(width)}x{int(height)} != calibration {camera.width}x{camera.height}')
    k_arr = np.asarray(list(k), dtype=np.float64)
    if k_arr.size != 9:
        problems.append(f'K has {k_arr.size} numbers, expected 9')
    else:
        diff = np.abs(k_arr.reshape(3, 3) - camera.K)
        if not np.all(np.isfinite(diff)) or diff.max() > k_tolerance:
            problems.append(f'K {np.round(k_arr, 4).tolist()} != calibration '
                            f'{np.round(camera.K.reshape(-1), 4).tolist()} '
                            f'(max difference {np.nanmax(diff):.4g} > {k_tolerance:g})')
    d_arr = np.asarray(list(d), dtype=np.float64)
    if d_arr.size and np.abs(d_arr).max() > 1e-9:
        problems.append(f'distortion D {np.round(d_arr, 6).tolist()} is not zero (use rectified images)')
    return problems


def check_camera_info(camera: PinholeCamera, width: int, height: int, k: Sequence[float],
                      d: Sequence[float] = (), k_tolerance: float = 1e-3) -> None:
    """Raise ``CameraInfoMismatch`` naming the camera if its camera_info disagrees with the calibration."""
    problems = camera_info_problems(camera, width, height, k, d, k_tolerance)
    if problems:
        raise CameraInfoMismatch(f'camera {camera.name!r} ({camera.camera_info_topic}): camera_info disagrees with '
                                 f'the calibration: {"; ".join(problems)}')
