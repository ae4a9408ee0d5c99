"""Pinhole cameras in OpenCV convention and the cell's four side-view rig.

Convention (DESIGN.md §3): camera x right, y down, z forward; pixel (u, v) = (column, row) with
integer coordinates at pixel centers, so ``P = K [R | t]`` maps a world point to pixel indices.

pybullet's TinyRenderer draws with a principal point that is not the image center: measured
against segmentation centroids, the optical axis lands on column W/2 and row H/2 - 1 (pixel-index
convention; W/2 + 0.5 and H/2 - 0.5 in the continuous one). ``tiny_renderer_intrinsics`` encodes
that, and ``tests/test_cameras.py`` checks it to < 0.5 px at several image sizes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# OpenCV camera frame from OpenGL/pybullet camera frame (y and z flipped).
_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class PinholeCamera:
    """An ideal (undistorted) pinhole camera.

    Attributes:
        name: camera name, e.g. ``cam0``.
        width, height: image size in pixels.
        K: (3, 3) intrinsics.
        world_from_camera: (4, 4) rigid transform, camera frame (OpenCV) to world.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    world_from_camera: np.ndarray

    @property
    def camera_from_world(self) -> np.ndarray:
        """(4, 4) inverse of ``world_from_camera``."""
        return invert_rigid(self.world_from_camera)

    @property
    def projection(self) -> np.ndarray:
        """(3, 4) camera matrix ``K [R | t]`` (world to homogeneous pixels)."""
        return self.K @ self.camera_from_world[:3, :]

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points.

        Args:
            points_world: (N, 3) points in the world frame.
        Returns:
            uv: (N, 2) pixel coordinates (column, row); depth: (N,) camera-frame z in meters.
        """
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        cam = pts @ self.camera_from_world[:3, :3].T + self.camera_from_world[:3, 3]
        depth = cam[:, 2]
        uvw = cam @ self.K.T
        with np.errstate(divide='ignore', invalid='ignore'):
            uv = uvw[:, :2] / uvw[:, 2:3]
        return uv, depth

    def scaled(self, width: int, height: int) -> PinholeCamera:
        """The same camera at another resolution (K scaled about the continuous pixel grid)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[1, 1] *= sy
        # Pixel-index principal point: scale the continuous coordinate (index + 0.5).
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return PinholeCamera(self.name, width, height, K, self.world_from_camera.copy())


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of a (4, 4) rigid transform."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def tiny_renderer_intrinsics(width: int, height: int, vertical_fov_deg: float) -> np.ndarray:
    """(3, 3) K of an image rendered by pybullet's TinyRenderer with ``computeProjectionMatrixFOV``."""
    f = height / (2.0 * math.tan(math.radians(vertical_fov_deg) / 2.0))
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0 - 1.0], [0.0, 0.0, 1.0]])


def look_at_view_matrix(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) OpenGL view matrix (world to GL camera), as pybullet's ``computeViewMatrix``."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    f = target - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    V = np.eye(4)
    V[0, :3], V[1, :3], V[2, :3] = s, u, -f
    V[:3, 3] = -V[:3, :3] @ eye
    return V


def camera_from_gl_view(view: np.ndarray) -> np.ndarray:
    """(4, 4) OpenCV camera-from-world transform from a (4, 4) GL view matrix."""
    return _GL_TO_CV @ view


def gl_view_from_camera(camera: PinholeCamera) -> list[float]:
    """pybullet view matrix (16 floats, column-major) for an OpenCV camera."""
    V = _GL_TO_CV @ camera.camera_from_world
    return V.ravel(order='F').tolist()


@dataclass(frozen=True)
class RigConfig:
    """The default four side views: evenly spaced around the table, no top view (paper's real cell).

    The cameras look at ``target`` from ``distance`` meters (horizontal) and ``height`` meters up,
    the first one at ``first_azimuth_deg`` around the world z axis.
    """

    width: int = 64
    height: int = 64
    vertical_fov_deg: float = 45.0
    distance: float = 0.55
    camera_height: float = 0.38
    target: tuple[float, float, float] = (0.0, 0.0, 0.02)
    first_azimuth_deg: float = 45.0
    num_cameras: int = 4
    near: float = 0.05
    far: float = 3.0


def side_view_rig(cfg: RigConfig) -> list[PinholeCamera]:
    """The rig's cameras, ``cam0`` .. ``cam{n-1}``, with TinyRenderer-exact intrinsics."""
    K = tiny_renderer_intrinsics(cfg.width, cfg.height, cfg.vertical_fov_deg)
    cams = []
    for i in range(cfg.num_cameras):
        az = math.radians(cfg.first_azimuth_deg + 360.0 * i / cfg.num_cameras)
        eye = np.array([cfg.distance * math.cos(az), cfg.distance * math.sin(az), cfg.camera_height])
        cam_from_world = camera_from_gl_view(look_at_view_matrix(eye, np.array(cfg.target)))
        cams.append(PinholeCamera(f'cam{i}', cfg.width, cfg.height, K.copy(), invert_rigid(cam_from_world)))
    return cams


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
