#!/usr/bin/env python3
"""Occupancy dilation on CPU: ``dynamics.dilate_occupancy`` (ORs of shifted slices, one axis at a time) against a
3-D max pool with the same box kernel, on the grids one batched search step dilates (``--batch`` expansions ×
``--objects`` nodes × the shipped autoencoder's grid). Checks that both give the same grids, writes JSON.

    python benchmarks/model/dilation_speed.py --out benchmarks/model/results/dilation_speed.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from nerfdyn_bringup.demo_report import machine_info
from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_model.checkpoint import default_checkpoint, load_checkpoint
from nerfdyn_model.dynamics import dilate_occupancy

OUT = Path(__file__).resolve().parent / 'results' / 'dilation_speed.json'


def max_pool_dilation(occupancy: torch.Tensor, radius: int) -> torch.Tensor:
    shape = occupancy.shape
    x = occupancy.reshape(-1, 1, *shape[-3:]).float()
    return (F.max_pool3d(x, 2 * radius + 1, stride=1, padding=radius) > 0).reshape(shape)


def milliseconds(fn, repeats: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1000


@stops_cleanly('dilation_speed')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--batch', type=int, default=16, help='expansions per batched model call')
    p.add_argument('--objects', type=int, default=5, help='nodes per scene (boxes and the pusher)')
    p.add_argument('--radius', type=int, nargs='+', default=[1, 2])
    p.add_argument('--fill', type=float, default=0.03, help='share of occupied voxels')
    p.add_argument('--repeats', type=int, default=50)
    p.add_argument('--threads', type=int, default=1)
    p.add_argument('--out', default=str(OUT))
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    grid = load_checkpoint(default_checkpoint())[0].cfg.grid
    occupancy = torch.rand(args.batch, args.objects, *grid, generator=torch.Generator().manual_seed(0)) < args.fill
    rows = []
    for r in args.radius:
        same = torch.equal(dilate_occupancy(occupancy, r), max_pool_dilation(occupancy, r))
        slices = milliseconds(lambda r=r: dilate_occupancy(occupancy, r), args.repeats)
        pooled = milliseconds(lambda r=r: max_pool_dilation(occupancy, r), args.repeats)
        rows.append({'radius': r, 'same_grids': same, 'shifted_slices_ms': slices, 'max_pool_ms': pooled,
                     'speedup': pooled / slices})
        print(f'radius {r}: shifted slices {slices:.2f} ms, max pool {pooled:.2f} ms ({pooled / slices:.1f}x), '
              f'same grids: {same}')
    result = {'command': ' '.join(['python', 'benchmarks/model/dilation_speed.py', *(argv or sys.argv[1:])]),
              'grids': [args.batch, args.objects, *grid], 'machine': {**machine_info(), 'torch_threads': args.threads},
              'rows': rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(f'wrote {args.out}')
    return 0 if all(row['same_grids'] for row in rows) else 1


if __name__ == '__main__':
    sys.exit(main())
