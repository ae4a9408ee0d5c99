"""The cell's four side-view rig and pybullet's camera conventions (the camera class: nerfdyn_common.calibration).

Convention (docs/design.md): camera x right, y down, z forward; pixel (u, v) = (column, row) with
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

from nerfdyn_common.calibration import (  # noqa: F401  (re-exported for the sim's tools and tests)
    PinholeCamera,
    invert_rigid,
    matrix_from_quaternion,
    quaternion_from_matrix,
)

# OpenCV camera frame from OpenGL/pybullet camera frame (y and z flipped).
_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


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
