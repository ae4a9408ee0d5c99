"""Latent trajectories: every frame of every bag encoded once by the autoencoder, cached on disk.

The dynamics model trains on these (paper Appendix C): one ``.npz`` per bag under the cache folder,
named after the bag, plus ``cache.json`` that records which autoencoder produced them (a cache made
by another checkpoint is rebuilt, never mixed in).

An episode's objects are those seen in its first frame; frames where one of them is not seen in any
view are marked not ``visible`` (their encoding is meaningless) and excluded from training pairs.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from nerfdyn_model.autoencoder import CompositionalAutoencoder
from nerfdyn_model.checkpoint import weights_digest
from nerfdyn_model.data import SceneFrame, scene_frames
from nerfdyn_perception.masks import Masker, load_object_table


@dataclass
class LatentEpisode:
    """One bag's encodings.

    Attributes:
        latents: (T, m, k) z_j per frame; centers: (T, m, 3); boxes: (T, m, 2, 3) visual-hull boxes.
        visible: (T, m) bool: object j seen in some view at frame t.
        labels: (m,) object-table labels; pusher_index: which of the m is the pusher (-1: none).
        gt_centers: (T, m, 3) simulator ground truth (NaN where unknown), for evaluation only.
        name: the bag's folder name; num_objects: boxes in the scene.
    """

    latents: np.ndarray
    centers: np.ndarray
    boxes: np.ndarray
    visible: np.ndarray
    labels: np.ndarray
    pusher_index: int
    gt_centers: np.ndarray
    name: str
    num_objects: int

    def save(self, path: Path) -> None:
        tmp = path.with_suffix('.tmp.npz')
        np.savez_compressed(tmp, latents=self.latents, centers=self.centers, boxes=self.boxes, visible=self.visible,
                            labels=self.labels, pusher_index=self.pusher_index, gt_centers=self.gt_centers,
                            name=self.name, num_objects=self.num_objects)
        os.replace(tmp, path)

    @staticmethod
    def load(path: Path) -> LatentEpisode:
        with np.load(path, allow_pickle=False) as d:
            return LatentEpisode(d['latents'], d['centers'], d['boxes'], d['visible'], d['labels'],
                                 int(d['pusher_index']), d['gt_centers'], str(d['name']), int(d['num_objects']))

    def __len__(self) -> int:
        return self.latents.shape[0]


@torch.no_grad()
def encode_frames(model: CompositionalAutoencoder, frames: list[SceneFrame], pusher_label: int | None,
                  name: str) -> LatentEpisode:
    """Encode the frames of one episode with the objects of its first frame."""
    labels = list(frames[0].object_labels)
    objs = torch.tensor(labels, dtype=torch.long)
    T, m = len(frames), len(labels)
    latents = np.zeros((T, m, model.cfg.latent_dim), np.float32)
    centers = np.zeros((T, m, 3), np.float32)
    boxes = np.zeros((T, m, 2, 3), np.float32)
    visible = np.zeros((T, m), bool)
    gt = np.full((T, m, 3), np.nan, np.float32)
    for t, f in enumerate(frames):
        images = torch.from_numpy(f.images).permute(0, 3, 1, 2).float().div(255.0)
        lab = torch.from_numpy(f.labels.astype(np.int64))
        state = model.encode(images, lab, torch.from_numpy(f.projections), objs)
        latents[t], centers[t], boxes[t] = state.latents.numpy(), state.centers.numpy(), state.boxes.numpy()
        seen = set(f.object_labels)
        visible[t] = [k in seen for k in labels]
        for i, k in enumerate(labels):
            if k in seen:
                gt[t, i] = f.gt_centers[f.object_labels.index(k)]
    pusher = labels.index(pusher_label) if pusher_label in labels else -1
    return LatentEpisode(latents, centers, boxes, visible, np.array(labels, np.int64), pusher, gt, name,
                         frames[0].num_objects)


def build_cache(model: CompositionalAutoencoder, checkpoint: Path, bags: list[Path], cache_dir: Path,
                progress: bool = True) -> list[Path]:
    """Encode every bag not yet in ``cache_dir`` (rebuilding if other weights made it); the .npz paths."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    meta_path = cache_dir / 'cache.json'
    digest = weights_digest(model)
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    if meta.get('weights_sha256') != digest:
        for old in cache_dir.glob('*.npz'):
            old.unlink()
        meta = {'checkpoint': str(checkpoint), 'weights_sha256': digest, 'config': model.cfg.to_dict()}
        meta_path.write_text(json.dumps(meta, indent=2))
    masker = Masker(load_object_table())
    pusher_label = masker.table.pusher_label
    model.eval()
    paths = []
    for bag in tqdm(bags, desc='encoding bags', unit='bag', disable=not progress):
        path = cache_dir / f'{Path(bag).name}.npz'
        if not path.is_file():
            frames = scene_frames(bag, model.cfg, masker)
            if not frames or not frames[0].object_labels:
                continue
            encode_frames(model, frames, pusher_label, Path(bag).name).save(path)
        paths.append(path)
    return paths


def load_cache(cache_dir: Path) -> list[LatentEpisode]:
    return [LatentEpisode.load(p) for p in sorted(Path(cache_dir).glob('*.npz')) if not p.name.endswith('.tmp.npz')]
