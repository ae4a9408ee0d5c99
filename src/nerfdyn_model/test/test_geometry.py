"""geometry.py against the simulator's cameras and hand-computed rays, boxes and grids."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nerfdyn_model.geometry import (
    camera_centers,
    inverse_transform_points,
    pixel_rays,
    project,
    quaternion_to_matrix,
    ray_box_bounds,
    scale_projections,
    voxel_centers,
)
from nerfdyn_sim.cameras import PinholeCamera, RigConfig, matrix_from_quaternion, side_view_rig

BOX_MIN = torch.tensor([-0.2, -0.2, 0.0])
BOX_MAX = torch.tensor([0.2, 0.2, 0.1])


@pytest.fixture(scope='module')
def cameras() -> list[PinholeCamera]:
    return side_view_rig(RigConfig(width=32, height=48))


def _projections(cameras: list[PinholeCamera]) -> torch.Tensor:
    return torch.tensor(np.stack([c.projection for c in cameras]), dtype=torch.float32)


def test_project_matches_pinhole_camera(cameras):
    pts = np.random.default_rng(0).uniform([-0.2, -0.2, 0.0], [0.2, 0.2, 0.1], size=(200, 3))
    uv, depth = project(torch.tensor(pts, dtype=torch.float32), _projections(cameras))
    assert uv.shape == (4, 200, 2) and depth.shape == (4, 200)
    for v, cam in enumerate(cameras):
        uv_ref, depth_ref = cam.project(pts)
        np.testing.assert_allclose(uv[v].numpy(), uv_ref, atol=2e-3)
        np.testing.assert_allclose(depth[v].numpy(), depth_ref, atol=1e-5)
        assert (depth_ref > 0).all()


def test_camera_centers(cameras):
    ref = np.stack([c.world_from_camera[:3, 3] for c in cameras])
    np.testing.assert_allclose(camera_centers(_projections(cameras)).numpy(), ref, atol=1e-5)


def test_pixel_rays_pass_through_their_pixels(cameras):
    rng = np.random.default_rng(1)
    pixels = torch.tensor(rng.uniform([0, 0], [31, 47], size=(50, 2)), dtype=torch.float32)
    pixels[:4] = torch.tensor([[0.0, 0.0], [31.0, 47.0], [15.0, 23.0], [7.0, 40.0]])   # integer pixel centers too
    for cam in cameras:
        P = torch.tensor(cam.projection, dtype=torch.float32)
        origins, dirs = pixel_rays(P, pixels)
        assert origins.shape == dirs.shape == (50, 3)
        np.testing.assert_allclose(origins.numpy(), np.broadcast_to(cam.world_from_camera[:3, 3], (50, 3)),
                                   atol=1e-5)
        np.testing.assert_allclose(dirs.norm(dim=1).numpy(), 1.0, atol=1e-6)
        for t in (0.3, 0.7, 1.5):
            uv, depth = cam.project((origins + t * dirs).double().numpy())
            np.testing.assert_allclose(uv, pixels.numpy(), atol=2e-3)
            assert (depth > 0).all(), 'rays must point in front of the camera'
        # the optical axis: the ray through the principal point is the camera's z axis
        _, axis_d = pixel_rays(P, torch.tensor([[cam.K[0, 2], cam.K[1, 2]]], dtype=torch.float32))
        np.testing.assert_allclose(axis_d[0].numpy(), cam.world_from_camera[:3, 2], atol=1e-5)


def test_scale_projections_matches_scaled_camera(cameras):
    for W, H in ((64, 96), (16, 24), (20, 30)):
        got = scale_projections(_projections(cameras), W / 32, H / 48)
        ref = np.stack([c.scaled(W, H).projection for c in cameras])
        np.testing.assert_allclose(got.numpy(), ref, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize(('origin', 'direction', 'near', 'far', 'hit'), [
    ((-1.0, 0.0, 0.05), (1.0, 0.0, 0.0), 0.8, 1.2, True),            # along +x through the whole box
    ((1.0, 0.1, 0.05), (-1.0, 0.0, 0.0), 0.8, 1.2, True),            # along -x
    ((0.0, 0.0, 0.05), (0.0, 0.0, 1.0), 0.0, 0.05, True),            # starts inside: near clamped to 0
    ((0.0, 0.0, 1.0), (0.0, 0.0, -1.0), 0.9, 1.0, True),             # from above, down to the table
    ((-1.0, -1.0, 0.05), (1.0, 1.0, 0.0), 0.8 * math.sqrt(2), 1.2 * math.sqrt(2), True),   # diagonal
    ((-1.0, 0.5, 0.05), (1.0, 0.0, 0.0), 0.0, 0.0, False),           # passes beside the box
    ((-1.0, 0.0, 0.05), (-1.0, 0.0, 0.0), 0.0, 0.0, False),          # points away from it
    ((-1.0, 0.0, 0.5), (1.0, 0.0, -0.1), 0.0, 0.0, False),           # still above the box where it is in x
])
def test_ray_box_bounds_known_rays(origin, direction, near, far, hit):
    d = torch.tensor([direction])
    d = d / d.norm(dim=1, keepdim=True)
    n, f, h = ray_box_bounds(torch.tensor([origin]), d, BOX_MIN, BOX_MAX)
    assert bool(h[0]) is hit
    assert float(n[0]) == pytest.approx(near, abs=1e-5)
    assert float(f[0]) == pytest.approx(far, abs=1e-5)


def test_ray_box_bounds_segment_is_inside_the_box(cameras):
    """Random camera rays: points between near and far are inside X, points just outside are not."""
    P = torch.tensor(cameras[0].projection, dtype=torch.float32)
    pixels = torch.tensor(np.random.default_rng(2).uniform([0, 0], [31, 47], size=(300, 2)), dtype=torch.float32)
    o, d = pixel_rays(P, pixels)
    n, f, h = ray_box_bounds(o, d, BOX_MIN, BOX_MAX)
    assert h.any() and (~h).any()
    for s in (0.01, 0.5, 0.99):
        p = o[h] + (n[h] + s * (f[h] - n[h])).unsqueeze(1) * d[h]
        assert ((p >= BOX_MIN - 1e-5) & (p <= BOX_MAX + 1e-5)).all()
    for t in (n[h] - 1e-3, f[h] + 1e-3):
        p = o[h] + t.unsqueeze(1) * d[h]
        assert (~((p > BOX_MIN) & (p < BOX_MAX)).all(dim=1)).all()


def test_voxel_centers_spacing_and_order():
    D, H, W = 4, 6, 8
    g = voxel_centers((-0.2, -0.2, 0.0), (0.2, 0.2, 0.1), (D, H, W))
    assert g.shape == (D, H, W, 3)
    step = torch.tensor([0.4 / W, 0.4 / H, 0.1 / D])                          # (x, y, z)
    torch.testing.assert_close(g[0, 0, 0], torch.tensor([-0.2, -0.2, 0.0]) + step / 2)
    torch.testing.assert_close(g[-1, -1, -1], torch.tensor([0.2, 0.2, 0.1]) - step / 2)
    # W runs along x, H along y, D along z; the other coordinates stay fixed along each axis
    for axis, coord in ((2, 0), (1, 1), (0, 2)):
        diff = g.diff(dim=axis)
        torch.testing.assert_close(diff[..., coord], torch.full_like(diff[..., coord], float(step[coord])))
        others = [c for c in range(3) if c != coord]
        torch.testing.assert_close(diff[..., others], torch.zeros_like(diff[..., others]))


def test_quaternion_and_inverse_transform():
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.normal(size=4)
        R = quaternion_to_matrix(torch.tensor(q, dtype=torch.float32))
        np.testing.assert_allclose(R.numpy(), matrix_from_quaternion(q), atol=1e-6)
    s = torch.tensor([0.03, -0.02, 0.01])
    quat = torch.tensor([0.0, 0.0, math.sin(math.pi / 8), math.cos(math.pi / 8)])     # 45° about z
    q7 = torch.cat([s, quat])
    x = torch.tensor(rng.uniform(-0.2, 0.2, size=(20, 3)), dtype=torch.float32)
    moved = x @ quaternion_to_matrix(quat).T + s                                        # R x + s
    torch.testing.assert_close(inverse_transform_points(moved, q7), x, atol=1e-6, rtol=0)
    # a pure translation: where a point moved by s came from is x - s
    torch.testing.assert_close(inverse_transform_points(x, torch.tensor([0.04, 0, 0, 0, 0, 0, 1.0])),
                               x - torch.tensor([0.04, 0.0, 0.0]))
