#!/usr/bin/env python3
"""One prediction step of the world model (4 boxes + pusher, L as configured): cached vs uncached,
fp32 vs bf16, batch 1 vs a batch of expansions. Writes benchmarks/model/results/dynamics_step_speed.json.

The rollout pushes the pusher toward the nearest box in 2 cm steps (contacts happen, so the GNN and
the occupancy decoding of touched objects run), from the first frame of a 4-object test bag.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_model.checkpoint import default_checkpoint, default_dynamics_checkpoint, load_checkpoint, load_dynamics
from nerfdyn_model.data import find_bags, scene_frames
from nerfdyn_model.world_model import WorldModel
from nerfdyn_perception.masks import Masker, load_object_table

OUT = Path(__file__).resolve().parent / 'results' / 'dynamics_step_speed.json'


def actions_toward_nearest(state, steps: int) -> np.ndarray:
    com = state.com[:, :2].numpy()
    a = state.pusher
    others = [i for i in range(len(com)) if i != a]
    j = min(others, key=lambda i: np.linalg.norm(com[i] - com[a]))
    d = com[j] - com[a]
    return np.repeat((0.02 * d / np.linalg.norm(d))[None], steps, 0).astype(np.float32)


def time_rollout(wm: WorldModel, frame, steps: int, repeats: int) -> dict:
    times = []
    for _ in range(repeats):
        state = wm.encode_frame(frame)                      # fresh memo each repeat
        acts = actions_toward_nearest(state, steps)
        for a in acts:
            t0 = time.perf_counter()
            state = wm.step(state, a)
            times.append(time.perf_counter() - t0)
    return {'ms_per_step_median': 1e3 * float(np.median(times)), 'ms_per_step_mean': 1e3 * float(np.mean(times)),
            'steps': len(times)}


def time_batch(wm: WorldModel, frame, batch: int, repeats: int) -> dict:
    state = wm.encode_frame(frame)
    rng = np.random.default_rng(0)
    times = []
    for _ in range(repeats):
        ang = rng.uniform(0, 2 * np.pi, batch)
        acts = torch.tensor(np.stack([np.cos(ang), np.sin(ang)], 1) * 0.02, dtype=torch.float32)
        t0 = time.perf_counter()
        wm.step_batch([state] * batch, acts)
        times.append(time.perf_counter() - t0)
    per = 1e3 * float(np.median(times)) / batch
    return {'batch': batch, 'ms_per_expansion_median': per, 'expansions_per_second': 1e3 / per}


@stops_cleanly('dynamics_step_speed')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--data', default='data/test4', help='4-object test bags (first bag, first frame)')
    p.add_argument('--dynamics', help='dynamics checkpoint (default: shipped full)')
    p.add_argument('--steps', type=int, default=10)
    p.add_argument('--repeats', type=int, default=3)
    p.add_argument('--threads', type=int, default=1)
    p.add_argument('--out', default=str(OUT))
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    ae, _ = load_checkpoint(default_checkpoint())
    net, _ = load_dynamics(args.dynamics or default_dynamics_checkpoint('full'))
    frame = scene_frames(find_bags([args.data])[0], ae.cfg, Masker(load_object_table()))[0]
    results = {}
    for cache in (True, False):
        for bf16 in (False, True):
            wm = WorldModel(ae, net, cache=cache, bf16=bf16)
            key = f'{"cached" if cache else "uncached"}_{"bf16" if bf16 else "fp32"}'
            results[key] = time_rollout(wm, frame, args.steps, args.repeats)
            print(f'{key}: {results[key]["ms_per_step_median"]:.1f} ms per step (median)', flush=True)
    for batch in (1, 16):
        wm = WorldModel(ae, net)
        results[f'batch_{batch}_fp32'] = time_batch(wm, frame, batch, 5)
        print(f'batch {batch}: {results[f"batch_{batch}_fp32"]["ms_per_expansion_median"]:.1f} ms per expansion')
    out = {'objects': len(frame.object_labels), 'message_steps': net.cfg.message_steps, 'config': net.cfg.to_dict(),
           'machine': {'cpu_count': os.cpu_count(), 'torch_threads': torch.get_num_threads()}, 'results': results}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
