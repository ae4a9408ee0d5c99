#!/usr/bin/env python3
"""Autoencoder learning curves at equal CPU time: one training run per lever, evaluated at fixed CPU-minutes.

Every lever is the base config (``cpu_mlp``, the CPU sizes with the MLP decoder, and
``phi_input=object_centered``) with one or more fields changed; all runs use the same data, seed and
thread count, and stop on the CPU time spent in training steps (``train_autoencoder --cpu-minutes``), so
runs on a shared machine compare fairly. Snapshots at
each CPU-minute mark are scored on the test bags' t = 0 frames (``evaluate``'s metrics: masked PSNR,
held-out-view PSNR, box and pusher center-of-mass error).

    # train a lever (one thread), then score its snapshots and draw every lever's curve
    python benchmarks/model/learning_curve.py train --lever volume --data data/train4 --cpu-minutes 40
    python benchmarks/model/learning_curve.py score --data data/test4 data/test8
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np
import torch

from nerfdyn_common.clean_stop import stops_cleanly

RESULTS = Path(__file__).resolve().parent / 'results' / 'learning_curve'
BASE = {'phi_input': 'object_centered'}
LEVERS: dict[str, dict] = {
    'mlp_input': {},                                                       # the paper's conditioning
    'mlp_film': {'nerf_conditioning': 'film'},
    'mlp_silhouette': {'silhouette_weight': 0.1, 'background_rays': 0.1},
    'volume': {'decoder': 'volume'},
    'volume_silhouette': {'decoder': 'volume', 'silhouette_weight': 0.1, 'background_rays': 0.1},
    # Φ's 8 x 32 x 32 lattice over 16 x 16 x 10 cm around the object (0.5 cm voxels in x, y) instead of
    # the whole workspace's 40 x 40 x 10 cm (1.25 cm), where a box fills a few voxels
    'volume_silhouette_phi_local': {'decoder': 'volume', 'silhouette_weight': 0.1, 'background_rays': 0.1,
                                    'phi_extent': [0.16, 0.16, 0.1]},
    # E reads 16 pixel-aligned CNN features (a 7 x 7 neighbourhood) beside each point's color
    'volume_silhouette_phi_local_image16': {'decoder': 'volume', 'silhouette_weight': 0.1, 'background_rays': 0.1,
                                            'phi_extent': [0.16, 0.16, 0.1], 'image_features': 16},
}
# Schedule levers: a config lever's fields plus train_autoencoder options (the run resumes from a copy of
# that lever's run, so both curves share everything up to the point where the schedule differs).
SCHEDULES: dict[str, tuple[str, list[str]]] = {
    'volume_silhouette_cooldown': ('volume_silhouette', ['--decay-from-cpu-minutes', '40',
                                                         '--final-lr-fraction', '0.05']),
    'volume_silhouette_phi_local_cooldown': ('volume_silhouette_phi_local', ['--decay-from-cpu-minutes', '100',
                                                                             '--final-lr-fraction', '0.05']),
}


def lever_overrides(name: str) -> dict:
    config_lever = SCHEDULES[name][0] if name in SCHEDULES else name
    if config_lever not in LEVERS:
        raise SystemExit(f'learning_curve: unknown lever {name!r}; choose from {sorted({*LEVERS, *SCHEDULES})}')
    return {**BASE, **LEVERS[config_lever]}


def schedule_args(name: str) -> list[str]:
    return SCHEDULES[name][1] if name in SCHEDULES else []


def branch_point(name: str) -> tuple[str, float] | None:
    """(the run a schedule lever branches from, at which CPU-minute), or None for a config lever."""
    if name not in SCHEDULES:
        return None
    parent, argv = SCHEDULES[name]
    return parent, float(argv[argv.index('--decay-from-cpu-minutes') + 1])


def train(args: argparse.Namespace) -> int:
    from nerfdyn_model.train_autoencoder import main as train_main

    out = Path(args.runs) / args.lever
    sets = [f'{k}={json.dumps(v)}' for k, v in lever_overrides(args.lever).items()]
    argv = ['--data', *args.data, '--out', str(out), '--config', 'cpu_mlp', '--set', *sets,
            '--cpu-minutes', str(args.cpu_minutes), '--snapshots', *map(str, args.snapshots),
            '--seed', str(args.seed), '--threads', str(args.threads), '--log-every', '50',
            '--checkpoint-every', '250', '--preview-every', '100000', '--quiet', *schedule_args(args.lever)]
    if args.resume:
        argv.append('--resume')
    print('learning_curve: train_autoencoder ' + ' '.join(argv), flush=True)
    return train_main(argv)


def score(args: argparse.Namespace) -> int:
    from nerfdyn_model.checkpoint import load_checkpoint
    from nerfdyn_model.data import find_bags, scene_frames
    from nerfdyn_model.evaluate import evaluate_frame, summarize
    from nerfdyn_perception.masks import Masker, load_object_table

    torch.set_num_threads(args.threads)
    masker = Masker(load_object_table())
    names = masker.table.names
    pusher = names[(masker.table.pusher_label or 1) - 1]
    result_path = Path(args.out)
    results = json.loads(result_path.read_text()) if result_path.is_file() else {'runs': {}}
    frames = None
    for run in sorted(Path(args.runs).iterdir()):
        snaps = sorted(run.glob('snapshot_*cpumin.pt'), key=lambda p: float(re.findall(r'[\d.]+', p.stem)[0]))
        if not snaps:
            continue
        entry = results['runs'].setdefault(run.name, {'points': {}})
        metrics_file = run / 'metrics.json'
        if metrics_file.is_file():
            m = json.loads(metrics_file.read_text())
            entry.update(config=m['config'], steps=m['step'], train_cpu_seconds=m.get('train_cpu_seconds'),
                         steps_per_cpu_second=m['step'] / max(m.get('train_cpu_seconds') or 1e-9, 1e-9),
                         history=[{k: h[k] for k in ('step', 'cpu_seconds', 'psnr') if k in h}
                                  for h in m['history']])
        for snap in snaps:
            minutes = re.findall(r'[\d.]+', snap.stem)[0]
            if minutes in entry['points'] and not args.rescore:
                continue
            model, extra = load_checkpoint(snap, bf16=False)
            model.eval()
            if frames is None:
                frames = {}
                for bag in find_bags(args.data):
                    for f in scene_frames(bag, model.cfg, masker)[:1]:
                        frames.setdefault(f.num_objects, []).append(f)
                frames = {n: fs[:args.frames] for n, fs in frames.items()}
            point = {'step': int(extra.get('step', 0)), 'train_cpu_seconds': float(extra.get('train_cpu_seconds', 0))}
            for n, fs in sorted(frames.items()):
                rows = [evaluate_frame(model, f, 'cpu', names) for f in fs]
                point[f'{n}_objects'] = summarize(rows, pusher)
            entry['points'][minutes] = point
            print(f'learning_curve: {run.name} @ {minutes} CPU-min (step {point["step"]}): ' +
                  ', '.join(f'{k} {v["masked_psnr_mean"]:.2f} dB / box CoM {v["com_error_cm_mean"]:.2f} cm'
                            for k, v in point.items() if k.endswith('objects')), flush=True)
            result_path.parent.mkdir(parents=True, exist_ok=True)
            result_path.write_text(json.dumps(results, indent=2))
    plot(results, result_path.with_suffix('.png'))
    return 0


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    keys = [('4_objects', 'masked_psnr_mean', 'masked PSNR, 4 objects (dB)'),
            ('8_objects', 'masked_psnr_mean', 'masked PSNR, 8 objects (dB)'),
            ('4_objects', 'heldout_view_psnr_mean', 'held-out-view PSNR, 4 objects (dB)'),
            ('4_objects', 'com_error_cm_mean', 'box CoM error, 4 objects (cm)')]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6))
    for ax, (group, metric, title) in zip(axes, keys, strict=True):
        for name, entry in sorted(results['runs'].items()):
            points = dict(entry['points'])
            branch = branch_point(name)
            if branch is not None:        # the curve starts where it left its parent's run
                parent = results['runs'].get(branch[0], {}).get('points', {})
                points.update({m: p for m, p in parent.items() if float(m) == branch[1]})
            pts = sorted((float(m), p[group][metric]) for m, p in points.items() if group in p)
            if pts:
                ax.plot(*np.array(pts).T, marker='o', label=name)
        ax.set_xlabel('training CPU-minutes (1 thread)')
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@stops_cleanly('learning_curve')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    sub = p.add_subparsers(dest='command', required=True)
    t = sub.add_parser('train', help="train one lever's run with CPU-minute snapshots")
    t.add_argument('--lever', required=True, choices=sorted({*LEVERS, *SCHEDULES}))
    t.add_argument('--data', nargs='+', required=True, help='training bags (datagen output)')
    t.add_argument('--cpu-minutes', type=float, default=40.0)
    t.add_argument('--snapshots', type=float, nargs='+', default=[10, 20, 40])
    t.add_argument('--resume', action='store_true', help='continue the run (e.g. to 80 CPU-minutes)')
    s = sub.add_parser('score', help="score every run's snapshots; JSON and PNG")
    s.add_argument('--data', nargs='+', required=True, help='test bags; their t = 0 frames are scored')
    s.add_argument('--frames', type=int, default=10, help='frames per object count (default 10)')
    s.add_argument('--out', default=str(RESULTS / 'learning_curve.json'))
    s.add_argument('--rescore', action='store_true', help='score snapshots already in the JSON again')
    for q in (t, s):
        q.add_argument('--runs', default='runs/learning_curve', help='one folder per lever')
        q.add_argument('--threads', type=int, default=1)
        q.add_argument('--seed', type=int, default=0)
    args = p.parse_args(argv)
    return train(args) if args.command == 'train' else score(args)


if __name__ == '__main__':
    sys.exit(main())
