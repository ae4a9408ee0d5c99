#!/usr/bin/env python3
"""Autoencoder training speed: steps/s of the ``cpu`` and ``paper`` configs, plain path vs fast path (issue 4, item 6).

One training step is what ``train_autoencoder`` does per iteration: draw a TrainingSample (rays in the
dilated union mask), forward, backward, Adam step. Variants per config:

- ``plain``: every sample of every ray through every object's NeRF (``dense=True``), bf16 off;
- ``fast``: visual-hull culling (each object's NeRF only inside its hull box), bf16 off;
- ``fast_bf16``: culling plus bf16 autocast of the NeRF.

Culling multiplies each object's density by its hull-box indicator; the paper config has it off, so
its ``fast`` variants turn it on (same numbers as ``plain`` with culling, see test_autoencoder.py).
Frames come from a small generated data set (fixed seed) unless ``--data`` is given; models, rays and
jitter are seeded, so every variant trains on the same frames. The result is the median of ``--steps``
timed steps after ``--warmup``. Numbers measured while other processes use the cores are not valid:
the JSON records the load average before and after.

    python benchmarks/model/train_speed.py                          # results/train_speed.json
    python benchmarks/model/train_speed.py --quick                  # smoke run, results/train_speed_quick.json
    python benchmarks/model/train_speed.py --configs cpu --steps 20 --variants plain fast
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_model.autoencoder import CompositionalAutoencoder
from nerfdyn_model.config import CONFIGS, AutoencoderConfig, named_config
from nerfdyn_model.data import SceneFrame, find_bags, load_scene_frames, training_sample
from nerfdyn_model.train_autoencoder import make_optimizer

RESULTS = Path(__file__).resolve().parent / 'results'
VARIANTS = {
    'plain': {'hull_culling': None, 'bf16': False, 'dense': True},     # None: keep the config's setting
    'fast': {'hull_culling': True, 'bf16': False, 'dense': False},
    'fast_bf16': {'hull_culling': True, 'bf16': True, 'dense': False},
}
QUICK_RAYS = 256


def machine() -> dict:
    """Cores, CPU model and flags that matter for bf16, torch build and threads, allocator settings."""
    model, flags = 'unknown', set()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            key, _, value = line.partition(':')
            if key.strip() == 'model name' and model == 'unknown':
                model = value.strip()
            elif key.strip() == 'flags' and not flags:
                flags = set(value.split())
    except OSError:
        pass
    return {
        'cpu_model': model,
        'cpu_count': os.cpu_count(),
        'cpus_available': len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count(),
        'cpu_flags': {f: f in flags for f in ('avx2', 'avx512f', 'avx512_bf16', 'amx_bf16', 'fma')},
        'torch': torch.__version__,
        'torch_threads': torch.get_num_threads(),
        'torch_interop_threads': torch.get_num_interop_threads(),
        'python': platform.python_version(),
        'platform': platform.platform(),
        'env': {k: os.environ.get(k) for k in ('OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'MALLOC_MMAP_MAX_',
                                               'MALLOC_TRIM_THRESHOLD_')},
    }


def load_frames(data: list[str] | None, cfg: AutoencoderConfig, seed: int, workdir: Path) -> tuple[list, dict]:
    """Frames at the config's image size: ``--data`` bags, or one generated 64 × 64 4-object episode."""
    if data:
        bags = find_bags(data)
        source = {'bags': [str(b) for b in bags]}
    else:
        from nerfdyn_sim.datagen import DatagenConfig, generate

        out = workdir / 'bags'
        if not out.exists():
            generate(DatagenConfig(out=str(out), num_objects=4, episodes=1, seed=seed, width=64, height=64,
                                   max_steps=7), progress=False)
        bags = find_bags([str(out)])
        source = {'generated': 'datagen num_objects=4 episodes=1 width=64 height=64 max_steps=7', 'seed': seed}
    frames = load_scene_frames(bags, cfg, progress=False)
    source['frames'] = len(frames)
    source['objects_per_frame'] = [len(f.object_labels) for f in frames]
    return frames, source


def stats_ms(seconds: list[float]) -> dict:
    t = np.asarray(seconds) * 1e3
    return {'median_ms': round(float(np.median(t)), 3), 'mean_ms': round(float(t.mean()), 3),
            'min_ms': round(float(t.min()), 3), 'max_ms': round(float(t.max()), 3)}


def run_variant(cfg: AutoencoderConfig, dense: bool, frames: list[SceneFrame], steps: int, warmup: int, seed: int,
                device: torch.device) -> dict:
    """Time ``warmup + steps`` training steps of a fresh model; medians over the timed steps."""
    torch.manual_seed(seed)
    model = CompositionalAutoencoder(cfg).to(device).train()
    optimizer = make_optimizer(model, cfg.learning_rate)
    rng = np.random.default_rng(seed)
    nerf_points: list[int] = []
    hook = model.nerf.register_forward_pre_hook(lambda _m, inputs: nerf_points.append(int(inputs[0].shape[0])))

    def sync() -> None:
        if device.type == 'cuda':
            torch.cuda.synchronize()

    parts: dict[str, list[float]] = {'step': [], 'sample': [], 'forward_backward': [], 'optimizer': []}
    losses, points = [], []
    for i in range(warmup + steps):
        nerf_points.clear()
        sync()
        t0 = time.perf_counter()
        sample = training_sample(frames[i % len(frames)], cfg, rng).to(device)
        t1 = time.perf_counter()
        loss, _ = model(sample, dense=dense)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        sync()
        t2 = time.perf_counter()
        optimizer.step()
        sync()
        t3 = time.perf_counter()
        if i >= warmup:
            for key, dt in (('step', t3 - t0), ('sample', t1 - t0), ('forward_backward', t2 - t1),
                            ('optimizer', t3 - t2)):
                parts[key].append(dt)
            losses.append(float(loss.detach()))
            points.append(sum(nerf_points))
    hook.remove()
    step = stats_ms(parts['step'])
    return {
        'steps_per_second': round(1e3 / step['median_ms'], 4),
        'step': step,
        **{f'{k}_median_ms': stats_ms(v)['median_ms'] for k, v in parts.items() if k != 'step'},
        'nerf_points_per_step_median': int(np.median(points)),
        'nerf_points_dense': cfg.rays_per_step * cfg.samples_per_ray,   # per object; x objects when dense
        'loss_first': round(losses[0], 6), 'loss_last': round(losses[-1], 6),
        'timed_steps': steps, 'warmup_steps': warmup,
    }


@stops_cleanly('train_speed')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog='\n\n'.join(__doc__.split('\n\n')[1:]))
    p.add_argument('--configs', nargs='+', default=None, choices=sorted(CONFIGS),
                   help='named configs to time (default: cpu paper; --quick: cpu)')
    p.add_argument('--variants', nargs='+', default=list(VARIANTS), choices=list(VARIANTS),
                   help='default: all (plain fast fast_bf16)')
    p.add_argument('--steps', type=int, default=None, help='timed steps per variant (default 10; --quick 3)')
    p.add_argument('--paper-steps', type=int, default=None,
                   help='timed steps for the paper config (default: min(--steps, 3): ~10 s or more per step on CPU)')
    p.add_argument('--warmup', type=int, default=None, help='untimed steps first (default 2; --quick 1)')
    p.add_argument('--out', type=Path, default=None,
                   help=f'JSON file (default {RESULTS}/train_speed.json, --quick: train_speed_quick.json)')
    p.add_argument('--data', nargs='+', help='bags or folders of bags (default: generate a small set)')
    p.add_argument('--threads', type=int, default=0, help='torch threads (default: torch decides)')
    p.add_argument('--device', default='cpu', help="'cpu' or 'cuda'")
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--set', nargs='*', default=[], metavar='FIELD=VALUE',
                   help='config overrides for every config (same syntax as train_autoencoder --set)')
    p.add_argument('--quick', action='store_true',
                   help=f'smoke run: 1 warm-up + 3 steps, rays_per_step <= {QUICK_RAYS}, cpu config only by default '
                        '(not comparable with full runs)')
    args = p.parse_args(argv)
    from nerfdyn_model.train_autoencoder import parse_overrides

    configs = args.configs or (['cpu'] if args.quick else ['cpu', 'paper'])
    steps = args.steps or (3 if args.quick else 10)
    warmup = args.warmup if args.warmup is not None else (1 if args.quick else 2)
    paper_steps = args.paper_steps or min(steps, 3)
    out = args.out or RESULTS / ('train_speed_quick.json' if args.quick else 'train_speed.json')
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    overrides = parse_overrides(args.set)

    report = {'benchmark': 'train_speed', 'quick': args.quick, 'command': ' '.join(sys.argv),
              'machine': machine(), 'device': str(device), 'seed': args.seed,
              'load_average_before': [round(x, 2) for x in os.getloadavg()],
              'note': 'steps/s = 1 / median step time (sample + forward + backward + Adam step); '
                      'numbers taken under CPU contention (load average above the core count) are not valid',
              'configs': {}}
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix='train_speed_') as tmp:
        for name in configs:
            base = named_config(name, **overrides)
            if args.quick:
                base = replace(base, rays_per_step=min(base.rays_per_step, QUICK_RAYS))
            frames, source = load_frames(args.data, base, args.seed, Path(tmp))
            n = paper_steps if name == 'paper' else steps
            entry = {'config': base.to_dict(), 'data': source, 'variants': {}}
            for variant in args.variants:
                spec = VARIANTS[variant]
                culling = base.hull_culling if spec['hull_culling'] is None else spec['hull_culling']
                cfg = replace(base, hull_culling=culling, bf16=spec['bf16'])
                print(f'{name:6s} {variant:10s} hull_culling={culling!s:5s} bf16={cfg.bf16!s:5s} '
                      f'dense={spec["dense"]!s:5s} ...', end='', flush=True)
                res = run_variant(cfg, spec['dense'], frames, n, warmup, args.seed, device)
                res.update({'hull_culling': culling, 'bf16': cfg.bf16, 'dense': spec['dense']})
                entry['variants'][variant] = res
                print(f' {res["steps_per_second"]:8.3f} steps/s  (median {res["step"]["median_ms"]:.1f} ms; '
                      f'fwd+bwd {res["forward_backward_median_ms"]:.1f} ms, '
                      f'{res["nerf_points_per_step_median"]:,} NeRF points)', flush=True)
            plain = entry['variants'].get('plain')
            if plain:
                entry['speedup_vs_plain'] = {v: round(r['steps_per_second'] / plain['steps_per_second'], 3)
                                             for v, r in entry['variants'].items() if v != 'plain'}
            report['configs'][name] = entry
    report['load_average_after'] = [round(x, 2) for x in os.getloadavg()]
    report['wall_seconds'] = round(time.monotonic() - t_start, 1)
    cores = report['machine']['cpus_available'] or 1
    report['contended'] = max(report['load_average_before'][0], report['load_average_after'][0]) > cores + 0.5
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + '\n')
    for name, entry in report['configs'].items():
        if 'speedup_vs_plain' in entry:
            print(f'{name}: speed-up over plain {entry["speedup_vs_plain"]}')
    if report['contended']:
        print(f'warning: load average {report["load_average_before"]} -> {report["load_average_after"]} on {cores} '
              'cores: other processes competed for the CPU, these numbers are not valid', file=sys.stderr)
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
