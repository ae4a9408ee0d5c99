"""Camera math: OpenCV intrinsics/extrinsics of the rig agree with what pybullet renders."""

import numpy as np
import pybullet as pb
import pytest

from nerfdyn_common.calibration import calibration_dict, parse_calibration
from nerfdyn_sim.cameras import (
    RigConfig,
    gl_view_from_camera,
    invert_rigid,
    matrix_from_quaternion,
    quaternion_from_matrix,
    side_view_rig,
)
from nerfdyn_sim.cell import CellConfig, ObjectSpec, PushingCell, Scene


def _gl_pixel(camera, rig, point):
    """Pixel (continuous, pixel-index convention) of a world point via pybullet's own GL matrices."""
    V = np.array(gl_view_from_camera(camera)).reshape(4, 4, order='F')
    P = np.array(pb.computeProjectionMatrixFOV(rig.vertical_fov_deg, rig.width / rig.height, rig.near,
                                               rig.far)).reshape(4, 4, order='F')
    clip = P @ V @ np.r_[point, 1.0]
    ndc = clip[:3] / clip[3]
    return np.array([(ndc[0] + 1) / 2 * rig.width - 0.5, (1 - ndc[1]) / 2 * rig.height - 0.5])


@pytest.mark.parametrize('size', [(64, 64), (640, 480)])
def test_projection_matches_gl_matrices_up_to_the_tiny_renderer_offset(size):
    rig = RigConfig(width=size[0], height=size[1])
    rng = np.random.default_rng(0)
    for cam in side_view_rig(rig):
        for point in rng.uniform([-0.2, -0.2, 0.0], [0.2, 0.2, 0.1], size=(20, 3)):
            uv, depth = cam.project(point[None])
            assert depth[0] > 0
            # K puts the principal point half a pixel right of and half a pixel above the GL center.
            # (GL matrices are float32, hence the tolerance.)
            np.testing.assert_allclose(uv[0] - _gl_pixel(cam, rig, point), [0.5, -0.5], atol=1e-4)


def test_rig_is_four_side_views_that_see_the_workspace():
    cams = side_view_rig(RigConfig())
    assert [c.name for c in cams] == ['cam0', 'cam1', 'cam2', 'cam3']
    for c in cams:
        optical_axis = c.world_from_camera[:3, 2]
        assert -0.8 < optical_axis[2] < -0.2, 'a side view looks down at an angle, not straight down'
        uv, depth = c.project(np.array([[0.0, 0.0, 0.0], [0.15, 0.15, 0.05], [-0.15, -0.15, 0.05]]))
        assert np.all(depth > 0)
        assert np.all((uv >= 0) & (uv < [c.width, c.height]))


@pytest.mark.parametrize('size', [(64, 64), (320, 240), (640, 480)])
def test_projected_points_land_on_segmentation_centroids(size):
    """Known 3D points (small cubes' centers) project within 0.5 px of their rendered centroid."""
    rig = RigConfig(width=size[0], height=size[1])
    cfg = CellConfig()
    edge = 0.02 if size[0] < 100 else 0.008
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.14, 0.14, size=(6, 2))
    objects = [ObjectSpec(f'o{i}', 'object', (0.2, 0.8, 0.2), 'box', (edge, edge, edge),
                          (float(x), float(y), edge / 2)) for i, (x, y) in enumerate(xy)]
    pusher = ObjectSpec('red', 'pusher', (0.9, 0.1, 0.1), 'cylinder', (0.03, 0.03, cfg.pusher_length),
                        (0.17, 0.17, cfg.push_height))
    with PushingCell(cfg, rig) as cell:
        cell.build(Scene(0, objects, pusher))
        _, seg = cell.render(segmentation=True)
        centers = cell.object_poses()[:, :3]
        worst = 0.0
        for v, cam in enumerate(cell.cameras):
            uv, _ = cam.project(centers)
            for k in range(len(objects)):
                rows, cols = np.nonzero(seg[v] == k + 1)
                if len(rows) < 4:   # hidden behind another cube in this view
                    continue
                err = np.hypot(cols.mean() - uv[k, 0], rows.mean() - uv[k, 1])
                worst = max(worst, err)
        assert worst < 0.5, f'worst projection error {worst:.3f} px at {size}'


def test_calibration_round_trip_and_scaling():
    cams = side_view_rig(RigConfig(width=640, height=480))
    back = parse_calibration(calibration_dict(cams)).cameras
    for a, b in zip(cams, back, strict=True):
        np.testing.assert_allclose(a.projection, b.projection, atol=1e-9)
    small = cams[0].scaled(64, 48)
    pts = np.array([[0.05, -0.02, 0.03], [-0.1, 0.1, 0.0]])
    np.testing.assert_allclose((cams[0].project(pts)[0] + 0.5) / 10.0, small.project(pts)[0] + 0.5, atol=1e-9)


def test_quaternion_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = matrix_from_quaternion(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(matrix_from_quaternion(quaternion_from_matrix(R)), R, atol=1e-12)
    T = side_view_rig(RigConfig())[0].world_from_camera
    np.testing.assert_allclose(invert_rigid(T) @ T, np.eye(4), atol=1e-12)
