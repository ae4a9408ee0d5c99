"""Actions as rigid transforms: T(q)[z_j] = Φ(y_j(R(q)^T(X_h − s(q)))) (paper Eq. 9, docs/design.md).

The unit tests use an untrained tiny model: they check the geometry and wiring of T(q), not what
the decoder makes of it. The IoU test needs the shipped checkpoint and is skipped without it.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from nerfdyn_model.autoencoder import CompositionalAutoencoder
from nerfdyn_model.encoder import ObjectEncoder, ObjectState, object_features
from nerfdyn_model.geometry import inverse_transform_points

SHIPPED = Path(__file__).resolve().parents[1] / 'models' / 'default' / 'autoencoder.pt'
IDENTITY = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
ROT90_Z = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])


@pytest.fixture
def scene(model, frames, tiny_cfg, make_sample):
    """(encoder, images, labels, projections, state) of the first frame, all four views."""
    model.eval()
    s = make_sample(frames[0], tiny_cfg)
    with torch.no_grad():
        state = model.encode(s.images, s.labels, s.projections, s.object_labels)
    return model.encoder, s.images, s.labels, s.projections, state


def _volumes(encoder: ObjectEncoder, images, labels, projections, object_labels, points) -> tuple:
    """y_j (m, C, D, H, W) and the view fraction (m, D, H, W) at points laid out like X_h."""
    D, H, W = encoder.cfg.grid
    y, fraction = object_features(encoder.E(images, labels, projections, points.reshape(-1, 3)), object_labels)
    return y.transpose(1, 2).reshape(len(object_labels), -1, D, H, W), fraction.reshape(-1, D, H, W)


def _phi_input(encoder: ObjectEncoder, y: torch.Tensor, fraction: torch.Tensor) -> torch.Tensor:
    return torch.cat([y, fraction.unsqueeze(1)], dim=1) if encoder.cfg.mask_channel else y


@torch.no_grad()
def test_identity_gives_the_encoding(scene):
    enc, images, labels, proj, state = scene
    moved = enc.transformed(images, labels, proj, state, IDENTITY)
    torch.testing.assert_close(moved.latents, state.latents, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(moved.centers, state.centers)
    torch.testing.assert_close(moved.boxes, state.boxes)
    assert moved.labels.tolist() == state.labels.tolist()


@torch.no_grad()
def test_translation_moves_centers_and_boxes_exactly(scene):
    enc, images, labels, proj, state = scene
    s = torch.tensor([0.037, -0.021, 0.004])
    moved = enc.transformed(images, labels, proj, state, torch.cat([s, IDENTITY[3:]]))
    torch.testing.assert_close(moved.centers, state.centers + s, atol=1e-6, rtol=0)
    torch.testing.assert_close(moved.boxes, state.boxes + s, atol=1e-6, rtol=0)
    assert not torch.allclose(moved.latents, state.latents), 'the latent must change with the feature volume'


@torch.no_grad()
def test_rotation_moves_centers_and_boxes(scene):
    enc, images, labels, proj, state = scene
    moved = enc.transformed(images, labels, proj, state, ROT90_Z)
    x, y, z = state.centers.unbind(-1)
    torch.testing.assert_close(moved.centers, torch.stack([-y, x, z], dim=-1), atol=1e-6, rtol=0)
    lo, hi = state.boxes[:, 0], state.boxes[:, 1]
    # (x, y) -> (-y, x): new x range [-y_max, -y_min], new y range [x_min, x_max]
    new_lo = torch.stack([-hi[:, 1], lo[:, 0], lo[:, 2]], -1)
    new_hi = torch.stack([-lo[:, 1], hi[:, 0], hi[:, 2]], -1)
    ref = torch.stack([new_lo, new_hi], 1)
    torch.testing.assert_close(moved.boxes, ref, atol=1e-6, rtol=0)


@torch.no_grad()
def test_one_voxel_shift_shifts_the_feature_volume(scene):
    """Moving by one voxel along x: y_j on X_h is the original volume shifted by one voxel along W,
    and T(q)[z_j] is Φ of that volume (its first column filled from the points just outside X)."""
    enc, images, labels, proj, state = scene
    grid = enc.grid_points
    step = float(enc.voxel_size[0])
    q = torch.tensor([step, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    y0, f0 = _volumes(enc, images, labels, proj, state.labels, grid)
    yq, fq = _volumes(enc, images, labels, proj, state.labels, inverse_transform_points(grid.reshape(-1, 3), q))
    assert y0.abs().sum() > 0 and f0.sum() > 0
    torch.testing.assert_close(yq[..., 1:], y0[..., :-1], atol=1e-5, rtol=1e-4)
    assert (fq[..., 1:] != f0[..., :-1]).float().mean() < 0.01, 'view fractions must shift with the volume'
    # the first column comes from the plane x - step, outside the grid: evaluate it directly
    y_edge, f_edge = _volumes(enc, images, labels, proj, state.labels, grid - torch.tensor([step, 0.0, 0.0]))
    vol = torch.cat([y_edge[..., :1], y0[..., :-1]], dim=-1)
    frac = torch.cat([f_edge[..., :1], f0[..., :-1]], dim=-1)
    expected = enc.Phi(_phi_input(enc, vol, frac))
    moved = enc.transformed(images, labels, proj, state, q)
    torch.testing.assert_close(moved.latents, expected, atol=1e-5, rtol=1e-4)
    # the opposite direction gives a different latent: the sign of s(q) matters
    back = enc.transformed(images, labels, proj, state, torch.tensor([-step, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]))
    assert not torch.allclose(back.latents, expected, atol=1e-4)


@torch.no_grad()
def test_rotation_rotates_the_feature_volume(scene):
    """A 90° turn about z maps X_h (square in x, y and centered on the z axis) onto itself:
    y_j on the rotated grid is the original volume with (h, w) -> (W-1-w, h)."""
    enc, images, labels, proj, state = scene
    _, H, W = enc.cfg.grid
    assert H == W and enc.cfg.workspace_min[:2] == tuple(-v for v in enc.cfg.workspace_max[:2])
    y0, f0 = _volumes(enc, images, labels, proj, state.labels, enc.grid_points)
    yq, fq = _volumes(enc, images, labels, proj, state.labels,
                      inverse_transform_points(enc.grid_points.reshape(-1, 3), ROT90_Z))
    torch.testing.assert_close(yq, y0.flip(-2).transpose(-1, -2), atol=1e-5, rtol=1e-4)
    assert (fq != f0.flip(-2).transpose(-1, -2)).float().mean() < 0.01
    moved = enc.transformed(images, labels, proj, state, ROT90_Z)
    expected = enc.Phi(_phi_input(enc, yq, fq))
    torch.testing.assert_close(moved.latents, expected, atol=1e-5, rtol=1e-4)


def test_transformed_is_differentiable_in_q(scene):
    """The GNN/planner may optimize over actions: gradients flow from T(q)[z] back to q."""
    enc, images, labels, proj, state = scene
    q = torch.tensor([0.01, 0.02, 0.0, 0.0, 0.0, 0.1, 1.0], requires_grad=True)
    moved = enc.transformed(images, labels, proj, state, q)
    (moved.latents.sum() + moved.centers.sum()).backward()
    assert q.grad is not None and torch.isfinite(q.grad).all() and q.grad[:3].abs().sum() > 0


# ---------------------------------------------------------------------- the shipped model
def _iou(a: torch.Tensor, b: torch.Tensor) -> float:
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else float('nan')


def _checkpoint() -> Path:
    """The shipped checkpoint, or ``NERFDYN_TEST_CHECKPOINT`` (to try a candidate before shipping it)."""
    return Path(os.environ.get('NERFDYN_TEST_CHECKPOINT', SHIPPED))


@pytest.mark.skipif(not _checkpoint().is_file(),
                    reason=f'no shipped autoencoder checkpoint at {SHIPPED} (issue 4 item 7 ships it)')
@torch.no_grad()
def test_shipped_model_shift_by_4cm_moves_the_occupancy(tmp_path):
    """Issue 4 item 2: the density decoded from T(q)[z_j] is the object's density moved by q.

    The object with the largest occupancy in the first frame of a fresh 64 × 64 4-object bag is
    moved 4 cm along x. Its moved occupancy is compared with the original density evaluated at
    X_h − s (exactly the original moved by 4 cm, which is 3.2 voxels at W = 32, so no rounding):
    IoU ≥ 0.8.
    """
    from nerfdyn_model.checkpoint import load_checkpoint
    from nerfdyn_model.data import scene_frames
    from nerfdyn_perception.masks import Masker, load_object_table
    from nerfdyn_sim.datagen import DatagenConfig, generate

    model, _ = load_checkpoint(_checkpoint())
    model: CompositionalAutoencoder = model.eval()
    cfg = model.cfg
    generate(DatagenConfig(out=str(tmp_path), num_objects=4, episodes=1, seed=7, width=64, height=64, max_steps=1),
             progress=False)
    frame = scene_frames(tmp_path / 'episode_00000', cfg, Masker(load_object_table()))[0]
    images = torch.from_numpy(frame.images).permute(0, 3, 1, 2).float() / 255.0
    labels = torch.from_numpy(frame.labels.astype(np.int64))
    proj = torch.from_numpy(frame.projections)
    state = model.encode(images, labels, proj, torch.tensor(frame.object_labels))
    occ = model.occupancy(state)
    j = int(occ.flatten(1).sum(1).argmax())
    assert occ[j].sum() >= 4, f'the largest occupancy has only {int(occ[j].sum())} voxels'
    one: ObjectState = state.select([j])
    s = torch.tensor([0.04, 0.0, 0.0])
    moved = model.encoder.transformed(images, labels, proj, one, torch.cat([s, IDENTITY[3:]]))
    occ_moved = model.occupancy(moved)[0]
    grid = model.encoder.grid_points.reshape(-1, 3)
    occ_ref = (model.densities(one, grid - s) > cfg.density_threshold).reshape(cfg.grid)
    iou, iou_unmoved = _iou(occ_moved, occ_ref), _iou(occ_moved, occ[j])
    com = model.centers_of_mass(moved)[0] - model.centers_of_mass(one)[0]
    in_box = ((grid >= one.boxes[0, 0]) & (grid <= one.boxes[0, 1])).all(-1).reshape(cfg.grid)
    # With hull culling a density that fills its box passes by the box's motion alone, and with the
    # object-relative NeRF input keeping z and moving only center and box is exact: report both baselines.
    kept = ObjectState(one.latents, moved.centers, moved.boxes, one.labels)
    iou_kept = _iou(model.occupancy(kept)[0], occ_ref)
    detail = (f'object label {frame.object_labels[j]}: IoU with the moved original {iou:.3f}, with the unmoved '
              f'{iou_unmoved:.3f}, keeping z {iou_kept:.3f} ({cfg.nerf_input} NeRF input); '
              f'voxels {int(occ[j].sum())} -> {int(occ_moved.sum())} '
              f'(hull box {int(in_box.sum())}); CoM shift {[round(v, 4) for v in com.tolist()]}')
    print(detail)
    assert iou >= 0.8, detail
    assert iou > iou_unmoved, detail


# ---------------------------------------------------------------------- Φ on a grid around the object
@pytest.fixture(params=[(), (0.16, 0.16, 0.1)], ids=['workspace_extent', 'local_extent'])
def centered_scene(request, frames, make_config, make_sample):
    cfg = make_config(phi_input='object_centered', phi_extent=request.param)
    torch.manual_seed(0)
    model = CompositionalAutoencoder(cfg).eval()
    s = make_sample(frames[0], cfg)
    with torch.no_grad():
        state = model.encode(s.images, s.labels, s.projections, s.object_labels)
    return model.encoder, s.images, s.labels, s.projections, state


@torch.no_grad()
def test_object_centered_reads_y_j_around_the_hull_center(centered_scene):
    """Φ's input for object j is y_j on X_h moved so that the workspace center lands on the object's
    visual-hull center: the same values the plain y_j gives at those points."""
    enc, images, labels, proj, state = centered_scene
    _, vol = enc.encode_with_volumes(images, labels, proj, state.labels)
    pts = enc.phi_points(state.centers)                                               # (m, N, 3)
    lo, hi = torch.tensor(enc.cfg.workspace_min), torch.tensor(enc.cfg.workspace_max)
    extent = torch.tensor(enc.cfg.phi_extent) if enc.cfg.phi_extent else hi - lo
    voxel = extent / torch.tensor(enc.cfg.grid[::-1], dtype=torch.float32)
    torch.testing.assert_close(pts.mean(dim=1), state.centers)
    # the lattice spans the extent to half a voxel inside each face, with the same voxels as X_h
    torch.testing.assert_close(pts.amax(dim=1) - pts.amin(dim=1), (extent - voxel).expand(len(pts), 3))
    if not enc.cfg.phi_extent:   # X_h itself, moved
        torch.testing.assert_close(pts[0] - pts[0, :1], enc.grid_points.reshape(-1, 3) - enc.grid_points[0, 0, :1])
    for j in range(len(state.labels)):
        y, fraction = _volumes(enc, images, labels, proj, state.labels[j:j + 1], pts[j])
        torch.testing.assert_close(vol[j:j + 1], _phi_input(enc, y, fraction), atol=1e-6, rtol=1e-5)
    assert (vol.abs().sum(dim=(1, 2, 3, 4)) > 0).all(), 'every object seen on its own grid'


@torch.no_grad()
def test_object_centered_latents_ignore_translations_and_follow_rotations(centered_scene):
    """With the grid moving with the object, T(q) for a translation keeps z exactly (and the stored
    volume needs no warp); a rotation still changes it."""
    enc, images, labels, proj, state = centered_scene
    q = torch.tensor([0.031, -0.017, 0.0, 0.0, 0.0, 0.0, 1.0])
    moved = enc.transformed(images, labels, proj, state, q)
    torch.testing.assert_close(moved.latents, state.latents, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(moved.centers, state.centers + q[:3])
    _, vol = enc.encode_with_volumes(images, labels, proj, state.labels)
    assert torch.equal(enc.warped_volumes(vol, q[:3].expand(len(vol), 3)), vol)
    turned = enc.transformed(images, labels, proj, state, ROT90_Z)
    assert not torch.allclose(turned.latents, state.latents, atol=1e-4)


def test_phi_input_is_validated(make_config):
    with pytest.raises(ValueError, match='phi_input'):
        make_config(phi_input='centred')
    with pytest.raises(ValueError, match='phi_extent'):
        make_config(phi_input='workspace', phi_extent=(0.16, 0.16, 0.1))
    with pytest.raises(ValueError, match='phi_extent'):
        make_config(phi_input='object_centered', phi_extent=(0.16, 0.0, 0.1))
