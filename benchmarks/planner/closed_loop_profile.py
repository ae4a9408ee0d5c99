#!/usr/bin/env python3
"""Where LS-RRT time goes during closed-loop planning, and how close the heavy part runs to the CPU's peak.

Runs ``plan_benchmark`` tasks (the full model, the shipped checkpoints unless told otherwise) with
cProfile on during each ``LatentRRT.plan`` call only, and splits the search's time by torch operator:

- ``decoder_hidden``: the volume decoder's hidden transposed convolutions (occupancy decoding);
- ``decoder_last``: its last layer, run as an ordinary convolution over 8 phases;
- ``dense``: linear layers (the GNN's MLPs and the decoder's input projection);
- ``volume_reads``: trilinear reads of the decoded volumes (grid_sample);
- ``rest``: everything else (Python, small tensor ops, the goal cost, target sampling).

Then times each decoder layer alone at a typical batch and compares its GFLOP/s with a one-thread
fp32 and bf16 matrix product: a layer near the sgemm rate is bound by arithmetic, and only less work
(or lower precision) makes it faster. Writes ``results/closed_loop_profile.json``.
"""

from __future__ import annotations

import argparse
import copy
import cProfile
import json
import math
import os
import pstats
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import torch
import torch.nn.functional as F

from nerfdyn_common.clean_stop import stops_cleanly

OUT = Path(__file__).resolve().parent / 'results' / 'closed_loop_profile.json'

# operator name (as cProfile lists torch's builtins) -> category
CATEGORIES = {'conv_transpose3d': 'decoder_hidden', 'conv3d': 'decoder_last', 'linear': 'dense',
              'grid_sampler': 'volume_reads'}


def task_args(a) -> SimpleNamespace:
    """The argument namespace plan_benchmark's run_task reads, with its defaults and this run's budgets."""
    from nerfdyn_planner.plan_benchmark import build_parser

    ns = build_parser().parse_args([])
    for key, value in vars(a).items():
        if hasattr(ns, key) and value is not None:
            setattr(ns, key, value)
    ns.trace = False
    return ns


def split_profile(stats: pstats.Stats) -> dict:
    """Seconds inside LatentRRT.plan (cumulative) and per category (the operators' own time)."""
    plan = [v for k, v in stats.stats.items() if k[2] == 'plan' and k[0].endswith('rrt.py')]
    total = sum(v[3] for v in plan)
    parts = dict.fromkeys(CATEGORIES.values(), 0.0)
    for (_, _, name), v in stats.stats.items():
        # builtins are listed as '<built-in method torch._C._nn.linear>'
        op = name.removeprefix('<built-in method ').removesuffix('>').split(' of ')[0].split('.')[-1]
        if op in CATEGORIES:
            parts[CATEGORIES[op]] += v[2]
    parts['rest'] = max(0.0, total - sum(parts.values()))
    return {'plan_seconds': total, 'seconds': parts,
            'share': {k: v / total if total else 0.0 for k, v in parts.items()}}


def _seconds(fn, repeats: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


@torch.no_grad()
def layer_rates(ae, batch: int, repeats: int) -> dict:
    """ms and GFLOP/s of each decoder layer on ``batch`` latents, as occupancy decoding runs them, and the
    one-thread matrix-product rates (fp32, bf16) for comparison."""
    from nerfdyn_model.field import phase_weight, transposed_conv_by_phases

    field = ae.nerf
    z = torch.randn(batch, ae.cfg.latent_dim)
    h = F.leaky_relu(field.project(z), 0.2).reshape(batch, field.channels[0], *field.base)
    h = h.contiguous(memory_format=torch.channels_last_3d)
    *hidden, last = field.up
    out = {}
    convs = [m for m in hidden if isinstance(m, torch.nn.ConvTranspose3d)]
    for i, conv in enumerate(convs):
        x = h
        s = _seconds(lambda conv=conv, x=x: conv(x), repeats)
        half = copy.deepcopy(conv).to(torch.bfloat16)
        xb = x.to(torch.bfloat16)
        s_bf16 = _seconds(lambda half=half, xb=xb: half(xb), repeats)
        h = F.leaky_relu(conv(x), 0.2)
        # kernel 4, stride 2: each output voxel sums C_in × 2³ products (one tap per axis and phase)
        flops = 2 * h.numel() * conv.in_channels * 8
        out[f'hidden_{i}'] = {'in': list(x.shape[1:]), 'out': list(h.shape[1:]), 'ms': s * 1e3,
                              'gflops_per_s': flops / s / 1e9, 'bf16_ms': s_bf16 * 1e3,
                              'bf16_gflops_per_s': flops / s_bf16 / 1e9}
    w, b = phase_weight(last.weight[:, :1]), last.bias[:1]
    x = h.contiguous(memory_format=torch.channels_last_3d)
    s = _seconds(lambda: transposed_conv_by_phases(x, w, b), repeats)
    flops = 2 * batch * math.prod(2 * d for d in x.shape[2:]) * x.shape[1] * 8
    out['last_density'] = {'in': list(x.shape[1:]), 'ms': s * 1e3, 'gflops_per_s': flops / s / 1e9}
    n = 1024
    for dtype in (torch.float32, torch.bfloat16):
        a, c = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
        s = _seconds(lambda a=a, c=c: a @ c, max(3, repeats // 4))
        name = f'matmul_{str(dtype).removeprefix("torch.")}'
        out[name] = {'n': n, 'ms': s * 1e3, 'gflops_per_s': 2 * n ** 3 / s / 1e9}
    return out


@stops_cleanly('closed_loop_profile')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--objects', type=int, default=4, help='boxes per task (default 4)')
    p.add_argument('--seeds', type=int, nargs='+', default=[3, 5], help='task seeds (default 3 5)')
    p.add_argument('--max-replans', type=int, default=3, help='plans per task (default 3)')
    p.add_argument('--max-pushes', type=int, default=40, help='pushes per task (default 40)')
    p.add_argument('--max-samples', type=int, default=3000)
    p.add_argument('--max-seconds', type=float, default=20.0)
    p.add_argument('--autoencoder', help='autoencoder checkpoint (default: the shipped one)')
    p.add_argument('--dynamics', help='full-model dynamics checkpoint (default: the shipped one)')
    p.add_argument('--batch', type=int, default=12, help='latents per decode in the layer timing (default 12)')
    p.add_argument('--repeats', type=int, default=40)
    p.add_argument('--out', default=str(OUT))
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    from plan_observer import around_each_plan

    from nerfdyn_model.world_model import WorldModel
    from nerfdyn_planner.plan_benchmark import run_task

    model = WorldModel.load(args.autoencoder, args.dynamics, variant='full')
    targs = task_args(SimpleNamespace(max_replans=args.max_replans, max_pushes=args.max_pushes,
                                      max_samples=args.max_samples, max_seconds=args.max_seconds,
                                      max_cycles=4 * args.max_pushes, threads=1))
    tasks, profiler = [], cProfile.Profile()

    def profiled(search, rrt, root):
        """The search alone is profiled: not the simulator, the renders or the encoder."""
        profiler.enable()
        try:
            return search()
        finally:
            profiler.disable()

    with around_each_plan(profiled):
        for seed in args.seeds:
            row = run_task(model, 'full', args.objects, seed, targs)
            tasks.append({k: row[k] for k in ('seed', 'success', 'pushes', 'replans', 'expansions',
                                              'expansion_seconds', 'tree_sizes')})
            print(f'seed {seed}: {row["expansions"]} expansions in {row["expansion_seconds"]:.1f} s '
                  f'({row["expansions"] / max(row["expansion_seconds"], 1e-9):.0f} /s, profiled)', flush=True)
    split = split_profile(pstats.Stats(profiler))
    layers = layer_rates(model.ae, args.batch, args.repeats)
    result = {'objects': args.objects, 'tasks': tasks, 'profile': split, 'decoder_layers': layers,
              'machine': {'cpu_count': os.cpu_count(), 'torch_threads': 1},
              'command': 'python benchmarks/planner/closed_loop_profile.py ' + ' '.join(argv or sys.argv[1:])}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print_summary(result, out)
    return 0


def print_summary(result: dict, path: Path) -> None:
    split, layers = result['profile'], result['decoder_layers']
    for k, v in split['share'].items():
        print(f'{k:15s} {v * 100:5.1f} %  ({split["seconds"][k]:.1f} s)')
    for k, v in layers.items():
        bf16 = f'  (bf16 {v["bf16_ms"]:.2f} ms, {v["bf16_gflops_per_s"]:.1f} GFLOP/s)' if 'bf16_ms' in v else ''
        print(f'{k:15s} {v["ms"]:7.2f} ms  {v["gflops_per_s"]:6.1f} GFLOP/s{bf16}')
    print(f'wrote {path}')


if __name__ == '__main__':
    sys.exit(main())
