#!/usr/bin/env python3
"""Accuracy of the color-threshold masks against pybullet's segmentation (issue 3, item 6).

For each setting (image size x number of objects) this renders ``--frames`` simulated frames: scenes
from the sim's sampler, pushed around with datagen's heuristic (push toward a random object in 2 cm
steps with direction noise), so that the pusher touches, moves and occludes objects. For every
object and the pusher, in every view, it compares the mask of its table label with the
segmentation: IoU = |M ∩ S| / |M ∪ S|.

Visibility: an object's visible pixel count in a view (segmentation) divided by the pixel count it
covers when rendered alone at the same pose (a second cell holding only that object, the pusher
moved under the table). The target (mean IoU >= 0.95) applies to object-views >= 50 % visible.

    python benchmarks/perception/mask_iou.py                      # 640x480 and 64x64, 4 and 8 objects, 100 frames each
    python benchmarks/perception/mask_iou.py --frames 20 --out /tmp/iou.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing as mp
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_common.commands import validate_command
from nerfdyn_perception.masks import MaskConfig, Masker, load_object_table
from nerfdyn_sim.cameras import RigConfig
from nerfdyn_sim.cell import CellConfig, ObjectSpec, PushingCell, Scene

DEFAULT_OUT = Path(__file__).resolve().parent / 'results' / 'mask_iou.json'
VISIBLE_FRACTION = 0.5


@dataclass(frozen=True)
class Setting:
    width: int
    height: int
    num_objects: int
    frames: int
    frames_per_episode: int
    seed: int
    kernels: tuple[int, ...]
    noise_std: float
    direction_noise: float = 0.3

    @property
    def name(self) -> str:
        return f'{self.width}x{self.height}_{self.num_objects}obj'


def _yaw(q: np.ndarray) -> float:
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _tilt_deg(q: np.ndarray) -> float:
    x, y = q[0], q[1]
    cos_tilt = 1 - 2 * (x * x + y * y)    # z axis of the body against world z
    return math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt))))


def _alone_pixels(solo: PushingCell, spec: ObjectSpec, pose: np.ndarray, pusher: ObjectSpec, is_pusher: bool):
    """(V,) pixels of ``spec`` at ``pose`` rendered with nothing else in the scene (the table stays)."""
    placed = dataclasses.replace(spec, position=tuple(float(v) for v in pose[:3]), yaw=_yaw(pose[3:]))
    hidden = dataclasses.replace(pusher, position=(0.0, 0.0, -1.0))   # under the table top
    # Either way the body of interest gets segmentation label 1 (the pusher of an empty scene is N + 1 = 1).
    solo.build(Scene(0, [], placed) if is_pusher else Scene(0, [placed], hidden))
    _, seg = solo.render(segmentation=True)
    return (seg == 1).reshape(seg.shape[0], -1).sum(axis=1)


def _episode_frames(cell: PushingCell, setting: Setting, episode: int, n_frames: int):
    """Yield (scene, images, seg, object poses, pusher pose) for n_frames frames of one pushed episode."""
    seed = setting.seed * 1_000_003 + setting.num_objects * 10_007 + episode
    rng = np.random.default_rng(seed)
    scene = cell.reset(seed, setting.num_objects)
    limits = cell.config.limits()
    target = int(rng.integers(setting.num_objects))
    for f in range(n_frames):
        if f > 0:
            # datagen's heuristic; several pushes between frames so that consecutive frames differ
            for _ in range(3):
                start = cell.pusher_target
                for _attempt in range(20):
                    d = cell.object_poses()[target, :2] - start[:2]
                    d /= max(np.linalg.norm(d), 1e-9)
                    d += rng.normal(0.0, setting.direction_noise, size=2)
                    d /= max(np.linalg.norm(d), 1e-9)
                    cand = start.copy()
                    cand[:2] += limits.max_step * d
                    if validate_command(cand, start, limits) is None:
                        cell.command_pusher(cand)
                        break
                    target = int(rng.integers(setting.num_objects))
        images, seg = cell.render(segmentation=True)
        yield scene, images, seg, cell.object_poses(), cell.pusher_pose()


def run_episode(args: tuple[Setting, int, int]) -> list[dict]:
    setting, episode, n_frames = args
    cv2.setNumThreads(1)
    rig = RigConfig(width=setting.width, height=setting.height)
    cell, solo = PushingCell(CellConfig(), rig), PushingCell(CellConfig(), rig)
    table = load_object_table()
    maskers = {k: Masker(table, MaskConfig(median_kernel=k)) for k in setting.kernels}
    rng = np.random.default_rng(episode)
    rows = []
    try:
        for f, (scene, images, seg, poses, pusher_pose) in enumerate(_episode_frames(cell, setting, episode, n_frames)):
            if setting.noise_std > 0:
                noisy = images.astype(np.float32) + rng.normal(0.0, setting.noise_std, size=images.shape)
                images = np.clip(np.round(noisy), 0, 255).astype(np.uint8)
            labels = {k: m.labels(images) for k, m in maskers.items()}
            bodies = [(i + 1, o, poses[i], False) for i, o in enumerate(scene.objects)]
            bodies.append((len(scene.objects) + 1, scene.pusher, pusher_pose, True))
            for seg_label, spec, pose, is_pusher in bodies:
                alone = _alone_pixels(solo, spec, pose, scene.pusher, is_pusher)
                lab = table.label_of(spec.name)
                for v in range(seg.shape[0]):
                    gt = seg[v] == seg_label
                    visible = int(gt.sum())
                    row = {'episode': episode, 'frame': f, 'view': v, 'name': spec.name, 'role': spec.role,
                           'visible_px': visible, 'alone_px': int(alone[v]),
                           'visibility': visible / int(alone[v]) if alone[v] else 0.0,
                           'tilt_deg': round(_tilt_deg(pose[3:]), 3)}
                    for k, lab_img in labels.items():
                        pred = lab_img[v] == lab
                        inter, union = int((gt & pred).sum()), int((gt | pred).sum())
                        row[f'iou_k{k}'] = inter / union if union else None
                        row[f'fp_px_k{k}'] = int((pred & ~gt).sum())
                    rows.append(row)
    finally:
        cell.close()
        solo.close()
    return rows


def _summary(values: list[float]) -> dict:
    if not values:
        return {'n': 0}
    a = np.asarray(values, dtype=np.float64)
    return {'n': int(a.size), 'mean': round(float(a.mean()), 5), 'p5': round(float(np.percentile(a, 5)), 5),
            'median': round(float(np.median(a)), 5), 'min': round(float(a.min()), 5)}


def summarize(rows: list[dict], kernels: tuple[int, ...]) -> dict:
    out: dict = {}
    for k in kernels:
        key = f'iou_k{k}'
        vis = [r for r in rows if r['visibility'] >= VISIBLE_FRACTION and r[key] is not None]
        seen = [r for r in rows if r['visible_px'] > 0 and r[key] is not None]
        out[f'median_kernel_{k}'] = {
            'object_views_at_least_50pct_visible': _summary([r[key] for r in vis]),
            'object_views_any_pixel_visible': _summary([r[key] for r in seen]),
            'objects_only_at_least_50pct_visible': _summary([r[key] for r in vis if r['role'] == 'object']),
            'pusher_at_least_50pct_visible': _summary([r[key] for r in vis if r['role'] == 'pusher']),
            'by_visibility': {
                f'{lo:.2f}-{hi:.2f}': _summary([r[key] for r in seen if lo <= r['visibility'] < hi])
                for lo, hi in ((0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.01))},
            'by_name': {n: _summary([r[key] for r in vis if r['name'] == n])
                        for n in sorted({r['name'] for r in vis})},
            'false_positive_px_when_not_visible': int(sum(r[f'fp_px_k{k}'] for r in rows if r['visible_px'] == 0)),
            'worst_5': sorted(({'episode': r['episode'], 'frame': r['frame'], 'view': r['view'], 'name': r['name'],
                                'iou': round(r[key], 4), 'visibility': round(r['visibility'], 3),
                                'visible_px': r['visible_px']} for r in vis), key=lambda d: d['iou'])[:5],
        }
    occluded = [r for r in rows if 0 < r['visibility'] < 0.9]
    out['occlusion'] = {'object_views': len(rows), 'visible': sum(r['visible_px'] > 0 for r in rows),
                        'partly_occluded_lt_90pct': len(occluded),
                        'below_50pct': sum(0 < r['visibility'] < VISIBLE_FRACTION for r in rows),
                        'max_tilt_deg': max((r['tilt_deg'] for r in rows), default=0.0)}
    return out


@stops_cleanly('mask_iou')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--sizes', default='640x480,64x64', help='comma-separated WxH (default 640x480,64x64)')
    p.add_argument('--objects', default='4,8', help='comma-separated object counts (default 4,8)')
    p.add_argument('--frames', type=int, default=100, help='frames per setting (default 100)')
    p.add_argument('--frames-per-episode', type=int, default=10, help='frames per pushed scene (default 10)')
    p.add_argument('--kernels', default='0,3,1',
                   help='median kernels to evaluate; 0 = auto, the mask_node default (default 0,3,1)')
    p.add_argument('--noise-std', type=float, default=0.0, help='Gaussian pixel noise added to the images (0..255)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--workers', type=int, default=os.cpu_count() or 1)
    p.add_argument('--out', type=Path, default=DEFAULT_OUT)
    a = p.parse_args(argv)
    sizes = [tuple(int(v) for v in s.split('x')) for s in a.sizes.split(',')]
    kernels = tuple(int(k) for k in a.kernels.split(','))
    settings = [Setting(w, h, n, a.frames, a.frames_per_episode, a.seed, kernels, a.noise_std)
                for w, h in sizes for n in (int(v) for v in a.objects.split(','))]
    results = {}
    t_all = time.perf_counter()
    with mp.get_context('fork').Pool(a.workers) as pool:
        for s in settings:
            t0 = time.perf_counter()
            n_ep = math.ceil(s.frames / s.frames_per_episode)
            jobs = [(s, e, min(s.frames_per_episode, s.frames - e * s.frames_per_episode)) for e in range(n_ep)]
            rows = [r for chunk in pool.imap(run_episode, jobs) for r in chunk]
            frames = len({(r['episode'], r['frame']) for r in rows})
            results[s.name] = {'setting': asdict(s), 'frames': frames, 'seconds': round(time.perf_counter() - t0, 1),
                               **summarize(rows, kernels)}
            head = results[s.name][f'median_kernel_{kernels[0]}']['object_views_at_least_50pct_visible']
            print(f'{s.name}: {frames} frames, {head["n"]} object-views >= 50 % visible: mean IoU {head["mean"]:.4f}, '
                  f'p5 {head["p5"]:.4f} (median kernel {kernels[0]}) [{results[s.name]["seconds"]:.0f} s]',
                  flush=True)
    doc = {
        'benchmark': 'mask_iou',
        'command': ' '.join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
        'definition': 'IoU per object per view of the table-label mask vs pybullet segmentation; visibility = '
                      'visible px / px when rendered alone at the same pose; target mean >= 0.95 for visibility >= 0.5',
        'config': {'sizes': a.sizes, 'objects': a.objects, 'frames': a.frames,
                   'frames_per_episode': a.frames_per_episode, 'kernels': list(kernels), 'noise_std': a.noise_std,
                   'seed': a.seed, 'object_table': str(load_object_table().source)},
        'machine': {'cpu_count': os.cpu_count(), 'workers': a.workers, 'opencv_threads': 1,
                    'platform': platform.platform(), 'python': platform.python_version(),
                    'opencv': cv2.__version__, 'numpy': np.__version__},
        'seconds': round(time.perf_counter() - t_all, 1),
        'results': results,
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(doc, indent=2) + '\n')
    print(f'wrote {a.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
