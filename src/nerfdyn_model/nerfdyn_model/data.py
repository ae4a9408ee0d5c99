"""Training data: cell bags → model-resolution frames with color-threshold masks.

Masks come from the perception color thresholds (as on the real cell), never from simulator
segmentation. Frames from any camera size are resized to the config's ``image_size`` and their
camera matrices scaled with them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from nerfdyn_common.bag import PARTIAL_DIR
from nerfdyn_common.dataset import Frame, load_episode
from nerfdyn_model.autoencoder import TrainingSample
from nerfdyn_model.config import AutoencoderConfig
from nerfdyn_model.geometry import scale_projections
from nerfdyn_perception.masks import Masker, ObjectTable, load_object_table


@dataclass
class SceneFrame:
    """One observation at model resolution.

    Attributes:
        images: (V, H, W, 3) uint8 RGB; labels: (V, H, W) uint8 (object-table labels).
        projections: (V, 3, 4) float32.
        object_labels: labels of the objects seen (>= ``min_pixels`` in some view), pusher included.
        gt_centers: (m, 3) ground-truth centers of those objects (NaN where unknown), for evaluation.
        source: ``bag:frame_index``; num_objects: boxes in the scene (pusher excluded).
    """

    images: np.ndarray
    labels: np.ndarray
    projections: np.ndarray
    object_labels: list[int]
    gt_centers: np.ndarray
    source: str
    num_objects: int


def resize_views(images: np.ndarray, labels: np.ndarray, projections: np.ndarray,
                 size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Views at the model's ``size`` = (W, H): images (V, H, W, 3) uint8 (area), labels (V, H, W)
    (nearest), camera matrices (V, 3, 4) float32 scaled with them."""
    W, H = size
    h0, w0 = images.shape[1:3]
    if (w0, h0) == (W, H):
        return images, labels, projections.astype(np.float32)
    images = np.stack([cv2.resize(im, (W, H), interpolation=cv2.INTER_AREA) for im in images])
    labels = np.stack([cv2.resize(lab, (W, H), interpolation=cv2.INTER_NEAREST) for lab in labels])
    projections = scale_projections(torch.from_numpy(np.asarray(projections, np.float64)), W / w0, H / h0)
    return images, labels, projections.numpy().astype(np.float32)


def seen_labels(labels: np.ndarray, num_labels: int, min_pixels: int) -> list[int]:
    """Labels 1..num_labels with at least ``min_pixels`` pixels in some view of (V, H, W) label images."""
    counts = np.array([np.bincount(lab.reshape(-1), minlength=num_labels + 1) for lab in labels])
    return [k for k in range(1, num_labels + 1) if counts[:, k].max() >= min_pixels]


def resize_frame(frame: Frame, size: tuple[int, int], masker: Masker) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Images, color-threshold labels and camera matrices at ``size`` = (W, H)."""
    return resize_views(frame.images, masker.labels(frame.images), frame.projections, size)


def scene_frames(bag: str | Path, cfg: AutoencoderConfig, masker: Masker, every: int = 1,
                 min_pixels: int = 3) -> list[SceneFrame]:
    """The frames of one bag (every ``every``-th), ready for the model."""
    episode = load_episode(bag)
    table: ObjectTable = masker.table
    out = []
    for idx, frame in enumerate(episode.frames[::every]):
        images, labels, projections = resize_frame(frame, cfg.image_size, masker)
        seen = seen_labels(labels, table.num_labels, min_pixels)
        centers = np.full((len(seen), 3), np.nan)
        for i, k in enumerate(seen):
            name = table.names[k - 1]
            if frame.pusher_name == name and frame.pusher_pose is not None:
                centers[i] = frame.pusher_pose[:3]
            elif name in frame.object_names and frame.object_poses is not None:
                centers[i] = frame.object_poses[frame.object_names.index(name), :3]
        out.append(SceneFrame(images, labels, projections, seen, centers, f'{bag}:{idx * every}',
                              len(frame.object_names)))
    return out


def load_scene_frames(bags: list[Path], cfg: AutoencoderConfig, every: int = 1, table_path: str | None = None,
                      progress: bool = True) -> list[SceneFrame]:
    masker = Masker(load_object_table(table_path))
    frames: list[SceneFrame] = []
    for bag in tqdm(bags, desc='loading bags', unit='bag', disable=not progress):
        frames += scene_frames(bag, cfg, masker, every)
    return frames


def find_bags(paths: list[str]) -> list[Path]:
    """Bag directories named directly or found (``metadata.yaml`` or ``*.mcap``) under the given folders
    (not those in a ``.partial`` folder: episodes datagen did not finish)."""
    bags: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise FileNotFoundError(f'{p} does not exist')
        if (p / 'metadata.yaml').is_file() or any(p.glob('*.mcap')):
            bags.append(p)
        else:   # an unfinished datagen episode (its run was killed) is not a bag of the set
            bags += sorted({m.parent for m in p.rglob('*.mcap') if PARTIAL_DIR not in m.relative_to(p).parts})
    if not bags:
        raise FileNotFoundError(f'no bags under {", ".join(paths)}')
    return bags


def dilate(mask: np.ndarray, pixels: int) -> np.ndarray:
    """(H, W) bool mask grown by ``pixels`` (square kernel)."""
    if pixels <= 0:
        return mask
    kernel = np.ones((2 * pixels + 1, 2 * pixels + 1), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), kernel) > 0


def target_and_mask(frame: SceneFrame, view: int, cfg: AutoencoderConfig) -> tuple[np.ndarray, np.ndarray]:
    """The training target I ∘ M_tot (H, W, 3) float in [0, 1] and the dilated union mask (H, W) bool."""
    union = np.isin(frame.labels[view], frame.object_labels)
    target = frame.images[view].astype(np.float32) / 255.0 * union[..., None]
    return target, dilate(union, cfg.mask_dilation)


def training_sample(frame: SceneFrame, cfg: AutoencoderConfig, rng: np.random.Generator) -> TrainingSample:
    """Rays sampled in the dilated union masks of ``target_views_per_step`` random views (one encoding
    serves them all), and a ``background_rays`` share of them outside those masks (target black).
    With probability ``holdout_view_probability`` the encoder does not see the first target view, so
    the model also learns to render views it was not given."""
    V = frame.images.shape[0]
    targets = rng.choice(V, size=min(cfg.target_views_per_step, V), replace=False).tolist()
    holdout = rng.random() < cfg.holdout_view_probability
    views = [v for v in range(V) if not (holdout and v == targets[0])]
    n_background = round(cfg.rays_per_step * cfg.background_rays)
    inner, outer, images = [], [], np.zeros((V, *frame.images.shape[1:]), np.float32)
    for v in targets:
        images[v], mask = target_and_mask(frame, v, cfg)
        for region, pool in ((mask, inner), (~mask, outer)):
            rows, cols = np.nonzero(region)
            pool.append((np.full(len(rows), v), rows, cols))
    picked = [_pick(inner, cfg.rays_per_step - n_background, rng)]
    if n_background:
        picked.append(_pick(outer, n_background, rng))
    ray_views, rows, cols = (np.concatenate(parts) for parts in zip(*picked, strict=True))
    rgb = images[ray_views, rows, cols]
    return TrainingSample(
        images=torch.from_numpy(frame.images).permute(0, 3, 1, 2).float() / 255.0,
        labels=torch.from_numpy(frame.labels.astype(np.int64)),
        projections=torch.from_numpy(frame.projections),
        object_labels=torch.tensor(frame.object_labels, dtype=torch.long),
        encoder_views=torch.tensor(views, dtype=torch.long),
        ray_views=torch.from_numpy(ray_views.astype(np.int64)),
        pixels=torch.from_numpy(np.stack([cols, rows], 1).astype(np.float32)),
        target_rgb=torch.from_numpy(rgb.astype(np.float32)),
        target_labels=torch.from_numpy(frame.labels[ray_views, rows, cols].astype(np.int64)),
    )


def _pick(pool: list[tuple[np.ndarray, np.ndarray, np.ndarray]], n: int,
          rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Up to ``n`` distinct (view, row, column) rays drawn from the pooled per-view pixel lists."""
    views, rows, cols = (np.concatenate(parts) for parts in zip(*pool, strict=True))
    pick = rng.choice(len(rows), size=min(n, len(rows)), replace=False)
    return views[pick], rows[pick], cols[pick]
