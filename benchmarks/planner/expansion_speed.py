#!/usr/bin/env python3
"""LS-RRT expansions per second on this CPU: the shipped `cpu` model, and the `paper` config's sizes
(untrained weights — speed only), for 1 and 2 torch threads and batch sizes 1 and 16.

``--models NAME=AUTOENCODER,DYNAMICS ...`` measures other checkpoints instead, ``--objects 2 4`` several
box counts, ``--plain`` also each volume model without its fast inference paths (phase convolution,
channels-last, the memo of predicted objects' grids, the GNN's messages only into the nodes it updates),
``--no-memo`` also each model without that memo alone, on the same scenes and seeds: the trees must be the
same, only faster; ``--bf16`` also each model with its GNN and occupancy decoding in bf16 (fast only where the
CPU has AVX512-BF16 or AMX).

One expansion = sample a target, pick the nearest node, predict the child with the world model
(pusher T(q) from the warped feature volume, GNN with adjacency re-estimated at every message-passing
step, occupancy of touched objects), goal cost. Scenes: the first frame of random 2-box tasks in the
simulator. Writes benchmarks/planner/results/expansion_speed.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_model.autoencoder import CompositionalAutoencoder
from nerfdyn_model.checkpoint import default_checkpoint, default_dynamics_checkpoint, load_checkpoint, load_dynamics
from nerfdyn_model.config import named_config
from nerfdyn_model.dynamics import DynamicsConfig, PropagationNetwork
from nerfdyn_model.world_model import WorldModel, native_bf16
from nerfdyn_perception.masks import Masker, load_object_table
from nerfdyn_planner.plan_benchmark import observation_from_cell
from nerfdyn_planner.rrt import LatentRRT, RRTConfig
from nerfdyn_planner.tasks import random_task
from nerfdyn_sim.cameras import RigConfig
from nerfdyn_sim.cell import CellConfig, PushingCell

OUT = Path(__file__).resolve().parent / 'results' / 'expansion_speed.json'


def observations(n_tasks: int, objects: int):
    masker = Masker(load_object_table())
    out = []
    for seed in range(n_tasks):
        task = random_task(objects, seed)
        with PushingCell(CellConfig(), RigConfig()) as cell:
            cell.build(task.to_scene())
            out.append((task, observation_from_cell(cell, masker, 0)))
    return out, masker.table.names


def measure(wm: WorldModel, scenes, names, samples: int, batch: int, replan: bool = False) -> dict:
    """Expansions/s of one plan per scene; ``replan``: of a second plan (another seed) from the same
    encoding, whose pusher memo the first plan filled (the closed loop gets this only while it keeps a
    template, e.g. through occluded views; a clean view brings a new template and an empty memo)."""
    rates, trees, paths = [], [], []
    for i, (task, obs) in enumerate(scenes):
        root = wm.encode_observation(obs)
        # a run that solves its task stops early: the rate is per expansion either way
        for seed in ((i, 100 + i) if replan else (i,)):
            cfg = RRTConfig(max_samples=samples, max_seconds=600, batch=batch, seed=seed,
                            push_rollouts=0)   # the search's own expansions, not a rollout that may solve at once
            res = LatentRRT(wm, task, names, cfg).plan(root)
        rates.append(res.expansions_per_second)
        trees.append(res.tree_size)
        paths.append(np.round(res.com_path, 4).tolist())
    return {'expansions_per_second_median': float(np.median(rates)), 'runs': [float(r) for r in rates],
            'tree_sizes': trees, 'com_paths': paths}


@stops_cleanly('expansion_speed')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--samples', type=int, default=400, help='tree size per run')
    p.add_argument('--tasks', type=int, default=3)
    p.add_argument('--paper-samples', type=int, default=64)
    p.add_argument('--threads', type=int, nargs='+', default=[1, 2], help='torch thread counts to measure')
    p.add_argument('--objects', type=int, nargs='+', default=[2], help='boxes per scene (default 2)')
    p.add_argument('--models', nargs='+', metavar='NAME=AE,DYNAMICS',
                   help='checkpoint pairs to measure (batch 16) instead of the default table')
    p.add_argument('--plain', action='store_true', help='with --models: also each volume model on its plain path')
    p.add_argument('--no-memo', action='store_true',
                   help="with --models: also each model without the memo of predicted objects' grids")
    p.add_argument('--bf16', action='store_true',
                   help='with --models: also each model with the GNN and occupancy decoding in bf16')
    p.add_argument('--out', default=str(OUT))
    args = p.parse_args(argv)
    if args.models:
        return compare_models(args)
    scenes, names = observations(args.tasks, 2)
    ae, _ = load_checkpoint(default_checkpoint())
    net, _ = load_dynamics(default_dynamics_checkpoint('full'))
    torch.manual_seed(0)
    paper_ae = CompositionalAutoencoder(named_config('paper')).eval()
    paper_net = PropagationNetwork(DynamicsConfig(latent_dim=paper_ae.cfg.latent_dim)).eval()
    results = {}
    for threads in args.threads:
        torch.set_num_threads(threads)
        for batch in (1, 16):
            key = f'cpu_threads{threads}_batch{batch}'
            results[key] = measure(WorldModel(ae, net), scenes, names, args.samples, batch)
            print(f'{key}: {results[key]["expansions_per_second_median"]:.1f} expansions/s', flush=True)
        key = f'cpu_threads{threads}_batch16_replan'
        results[key] = measure(WorldModel(ae, net), scenes, names, args.samples, 16, replan=True)
        print(f'{key}: {results[key]["expansions_per_second_median"]:.1f} expansions/s (second plan, warm '
              'pusher memo)', flush=True)
        key = f'paper_threads{threads}_batch16'
        results[key] = measure(WorldModel(paper_ae, paper_net), scenes[:1], names, args.paper_samples, 16)
        print(f'{key}: {results[key]["expansions_per_second_median"]:.1f} expansions/s (untrained weights)', flush=True)
    out = {'objects': 2, 'samples_per_run': args.samples, 'paper_samples_per_run': args.paper_samples,
           'machine': {'cpu_count': os.cpu_count()}, 'results': results,
           'note': 'paper config with untrained weights: its occupancy grids differ, so the GNN and decoding '
                   'workload differs from a trained paper model; speed indication only'}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f'wrote {args.out}')
    return 0


def compare_models(args) -> int:
    """Batch-16 expansions/s of each --models pair (and its plain path with --plain) per box count and
    thread count; with --plain, whether the fast path grew the same trees."""
    models = {}
    for item in args.models:
        name, _, paths = item.partition('=')
        ae_path, _, dyn_path = paths.partition(',')
        if not (name and ae_path and dyn_path):
            raise SystemExit(f'expansion_speed: --models wants NAME=AUTOENCODER,DYNAMICS, got {item!r}')
        models[name] = (load_checkpoint(ae_path)[0].eval(), load_dynamics(dyn_path)[0].eval())
    results, same_trees = {}, {}
    for n in args.objects:
        scenes, names = observations(args.tasks, n)
        for threads in args.threads:
            torch.set_num_threads(threads)
            for name, (ae, net) in models.items():
                volume = hasattr(ae.nerf, 'fast_path')
                paths = [('', True, True)] + ([('_plain', False, False)] if args.plain and volume else []) + \
                    ([('_no_memo', True, False)] if args.no_memo else [])
                for suffix, fast, memo in paths:
                    if volume:
                        ae.nerf.fast_path = fast
                    net.sparse_inference = fast
                    key = f'{name}{suffix}_{n}objects_threads{threads}_batch16'
                    results[key] = measure(WorldModel(ae, net, node_memo=memo), scenes, names, args.samples, 16)
                    print(f'{key}: {results[key]["expansions_per_second_median"]:.1f} expansions/s', flush=True)
                default = results[f'{name}_{n}objects_threads{threads}_batch16']
                for suffix, _, _ in paths[1:]:
                    other = results[f'{name}{suffix}_{n}objects_threads{threads}_batch16']
                    same_trees[f'{name}{suffix}_{n}objects_threads{threads}'] = \
                        default['tree_sizes'] == other['tree_sizes'] and default['com_paths'] == other['com_paths']
                if volume:
                    ae.nerf.fast_path = True
                net.sparse_inference = True
                if args.bf16:
                    key = f'{name}_bf16_{n}objects_threads{threads}_batch16'
                    results[key] = measure(WorldModel(ae, net, bf16=True), scenes, names, args.samples, 16)
                    print(f'{key}: {results[key]["expansions_per_second_median"]:.1f} expansions/s', flush=True)
    out = {'samples_per_run': args.samples, 'tasks': args.tasks, 'objects': args.objects,
           'models': {item.partition('=')[0]: item.partition('=')[2] for item in args.models},
           'machine': {'cpu_count': os.cpu_count(), 'native_bf16': native_bf16()}, 'results': results,
           'same_trees_as_the_default_path': same_trees,
           'command': ' '.join(['expansion_speed.py', *sys.argv[1:]])}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
