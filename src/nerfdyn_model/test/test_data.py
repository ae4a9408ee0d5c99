"""data.py: frames at model resolution, rays in the dilated union mask, the I ∘ M_tot target, held-out views."""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest

from nerfdyn_common.dataset import load_episode
from nerfdyn_model.data import SceneFrame, find_bags, resize_frame, scene_frames, training_sample
from nerfdyn_perception.masks import Masker, load_object_table


def _dilated_union(frame: SceneFrame, view: int, pixels: int) -> np.ndarray:
    """Reference dilation (square kernel) of the union of the frame's object masks, without cv2."""
    union = np.isin(frame.labels[view], frame.object_labels)
    H, W = union.shape
    padded = np.pad(union, pixels)
    out = np.zeros_like(union)
    for dr in range(2 * pixels + 1):
        for dc in range(2 * pixels + 1):
            out |= padded[dr:dr + H, dc:dc + W]
    return out


def _ray_arrays(sample) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    cols, rows = sample.pixels.numpy().T
    assert np.array_equal(cols, np.round(cols)) and np.array_equal(rows, np.round(rows))
    return sample.ray_views.numpy(), rows.astype(int), cols.astype(int), sample.target_rgb.numpy()


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_rays_lie_in_the_dilated_union_mask_and_targets_are_masked(frames, tiny_cfg, seed):
    frame = frames[seed % len(frames)]
    sample = training_sample(frame, tiny_cfg, np.random.default_rng(seed))
    views, rows, cols, rgb = _ray_arrays(sample)
    assert len(views) == tiny_cfg.rays_per_step
    assert len(np.unique(views)) <= tiny_cfg.target_views_per_step
    assert len({(v, r, c) for v, r, c in zip(views, rows, cols, strict=True)}) == len(views), 'duplicate rays'
    for v, r, c, t in zip(views, rows, cols, rgb, strict=True):
        assert _dilated_union(frame, v, tiny_cfg.mask_dilation)[r, c]
        if frame.labels[v, r, c] in frame.object_labels:
            np.testing.assert_allclose(t, frame.images[v, r, c] / 255.0, atol=1e-6)
        else:
            assert (t == 0).all(), 'target must be I ∘ M_tot: zero outside the union mask'


def test_all_rays_cover_exactly_the_dilated_mask(frames, tiny_cfg):
    """With more rays than pixels, every pixel of the dilated union mask (and nothing else) is a ray."""
    cfg = replace(tiny_cfg, rays_per_step=10**6, target_views_per_step=4)
    frame = frames[0]
    sample = training_sample(frame, cfg, np.random.default_rng(0))
    views, rows, cols, rgb = _ray_arrays(sample)
    for v in range(frame.images.shape[0]):
        got = np.zeros(frame.labels.shape[1:], bool)
        got[rows[views == v], cols[views == v]] = True
        ref = _dilated_union(frame, v, cfg.mask_dilation)
        assert np.array_equal(got, ref), f'view {v}'
        ring = ref & ~np.isin(frame.labels[v], frame.object_labels)
        assert ring.any(), 'the dilation adds background pixels (targets 0) around the objects'
    outside = ~np.isin(frame.labels[views, rows, cols], frame.object_labels)
    assert outside.any() and (rgb[outside] == 0).all() and (rgb[~outside].sum(1) > 0).any()


def test_holdout_excludes_the_first_target_view(frames, tiny_cfg):
    V = frames[0].images.shape[0]
    always = replace(tiny_cfg, holdout_view_probability=1.0, target_views_per_step=1)
    for seed in range(6):
        s = training_sample(frames[0], always, np.random.default_rng(seed))
        target = int(s.ray_views[0])
        assert (s.ray_views == target).all()
        assert sorted(s.encoder_views.tolist()) == [v for v in range(V) if v != target]
    two = replace(tiny_cfg, holdout_view_probability=1.0, target_views_per_step=2)
    for seed in range(6):
        s = training_sample(frames[0], two, np.random.default_rng(seed))
        # the first target view is the one rng.choice drew first (same seed, same draw)
        first = int(np.random.default_rng(seed).choice(V, size=2, replace=False)[0])
        assert sorted(s.encoder_views.tolist()) == [v for v in range(V) if v != first]
        assert first in s.ray_views.tolist()
    never = replace(tiny_cfg, holdout_view_probability=0.0)
    for seed in range(3):
        assert training_sample(frames[0], never, np.random.default_rng(seed)).encoder_views.tolist() == list(range(V))


def test_sample_tensors(frames, tiny_cfg):
    s = training_sample(frames[0], tiny_cfg, np.random.default_rng(0))
    V, H, W = frames[0].labels.shape
    assert s.images.shape == (V, 3, H, W) and float(s.images.min()) >= 0 and float(s.images.max()) <= 1
    assert s.labels.shape == (V, H, W) and s.projections.shape == (V, 3, 4)
    assert s.object_labels.tolist() == frames[0].object_labels
    assert s.pixels.shape == (tiny_cfg.rays_per_step, 2) and s.target_rgb.shape == (tiny_cfg.rays_per_step, 3)


@pytest.mark.parametrize('size', [(64, 64), (16, 16), (48, 40)])
def test_resize_frame_scales_projections(bag, size):
    episode = load_episode(bag)
    frame = episode.frames[0]
    images, labels, P = resize_frame(frame, size, Masker(load_object_table()))
    W, H = size
    assert images.shape == (4, H, W, 3) and labels.shape == (4, H, W) and P.shape == (4, 3, 4)
    pts = np.random.default_rng(0).uniform([-0.2, -0.2, 0.0], [0.2, 0.2, 0.1], size=(30, 3))
    for v, cam in enumerate(episode.cameras):
        scaled = cam.scaled(W, H)
        np.testing.assert_allclose(P[v], scaled.projection, rtol=1e-5, atol=1e-4)
        uv0, _ = cam.project(pts)
        homog = np.c_[pts, np.ones(len(pts))] @ P[v].T.astype(np.float64)
        uv = homog[:, :2] / homog[:, 2:]
        # pixel-center convention: continuous coordinate (index + 0.5) scales with the image
        np.testing.assert_allclose(uv, (uv0 + 0.5) * [W / cam.width, H / cam.height] - 0.5, atol=1e-3)
        np.testing.assert_allclose(uv, scaled.project(pts)[0], atol=1e-3)


def test_resized_labels_agree_with_projected_centers(bag, tiny_cfg):
    """At 64 × 64 the ground-truth object centers project onto pixels labelled with that object."""
    cfg = replace(tiny_cfg, image_size=(64, 64))
    frame = scene_frames(bag, cfg, Masker(load_object_table()))[0]
    assert frame.images.shape[1:3] == (64, 64)
    hits, total = 0, 0
    for j, label in enumerate(frame.object_labels):
        if np.isnan(frame.gt_centers[j]).any():
            continue
        for v in range(4):
            u, w, d = frame.projections[v].astype(np.float64) @ np.r_[frame.gt_centers[j], 1.0]
            col, row = round(u / d), round(w / d)
            total += 1
            hits += 0 <= col < 64 and 0 <= row < 64 and frame.labels[v, row, col] == label
    assert total >= 8 and hits >= 0.75 * total, f'{hits}/{total}'


def test_find_bags_skips_the_episodes_datagen_did_not_finish(bag_root, tmp_path):
    root = tmp_path / 'set'
    shutil.copytree(bag_root / 'episode_00000', root / 'episode_00000')
    shutil.copytree(bag_root / 'episode_00000', root / '.partial' / 'episode_00001')   # a killed run's leftover
    assert find_bags([str(root)]) == [root / 'episode_00000']
