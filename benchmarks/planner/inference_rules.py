#!/usr/bin/env python3
"""What the full model's inference rules cost the search: LS-RRT expansions per CPU-second, objects decoded per
expansion and the GNN's planar updates, per rule, on the first frame of random box-sorting tasks.

A rule is a set of dynamics overrides (``DynamicsConfig`` fields), e.g. ``dilated='{"inference_dilation": 1}'``.
The same scenes and search seeds for every rule; the rules change the trees (they are model rules, not faster
paths of one), so each plan's outcome is reported beside its speed. Writes JSON (``--out``).

    python benchmarks/planner/inference_rules.py --objects 4 --tasks 2 --samples 300 \\
        --rules paper='{}' dilated='{"inference_dilation": 1}' --out benchmarks/planner/results/inference_rules.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from nerfdyn_bringup.demo_report import machine_info
from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_model import dynamics
from nerfdyn_model.checkpoint import CheckpointError
from nerfdyn_model.world_model import WorldModel, native_bf16
from nerfdyn_perception.masks import Masker, load_object_table
from nerfdyn_planner.plan_benchmark import observation_from_cell
from nerfdyn_planner.rrt import LatentRRT, RRTConfig
from nerfdyn_planner.tasks import random_task
from nerfdyn_sim.cameras import RigConfig
from nerfdyn_sim.cell import CellConfig, PushingCell

OUT = Path(__file__).resolve().parent / 'results' / 'inference_rules.json'


def parse_rule(text: str) -> tuple[str, dict]:
    name, sep, overrides = text.partition('=')
    if not sep or not name:
        raise argparse.ArgumentTypeError(f'a rule is NAME=JSON, got {text!r}')
    try:
        value = json.loads(overrides)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f'rule {name}: {exc}') from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f'rule {name}: the overrides are a JSON object')
    return name, value


class UpdateRecorder:
    """Records the planar length (m) of every node update the sparse GNN computes, while active."""

    def __init__(self) -> None:
        self.lengths: list[np.ndarray] = []
        self._original = dynamics.PropagationNetwork.propagate_sparse

    def __enter__(self) -> UpdateRecorder:
        original, lengths = self._original, self.lengths

        def recorded(net, zn0, zn, centers, start, adjacency, update):
            dz, dc = original(net, zn0, zn, centers, start, adjacency, update)
            lengths.append(dc[update][:, :2].norm(dim=-1).numpy().copy())
            return dz, dc

        dynamics.PropagationNetwork.propagate_sparse = recorded
        return self

    def __exit__(self, *exc) -> None:
        dynamics.PropagationNetwork.propagate_sparse = self._original


@stops_cleanly('inference_rules')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--rules', nargs='+', type=parse_rule, required=True, metavar='NAME=JSON')
    p.add_argument('--objects', type=int, default=4, help='boxes per scene')
    p.add_argument('--tasks', type=int, default=2, help='scenes (random task seeds first-seed..)')
    p.add_argument('--first-seed', type=int, default=3)
    p.add_argument('--samples', type=int, default=300, help='tree size per plan')
    p.add_argument('--threads', type=int, default=1)
    p.add_argument('--out', default=str(OUT))
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    masker = Masker(load_object_table())
    observations = []
    for i in range(args.tasks):
        task = random_task(args.objects, args.first_seed + i)
        with PushingCell(CellConfig(), RigConfig()) as cell:
            cell.build(task.to_scene())
            observations.append((task, observation_from_cell(cell, masker, 0)))
    rows = []
    for name, overrides in args.rules:
        try:
            wm = WorldModel.load(**overrides)
        except (CheckpointError, TypeError) as exc:        # a bad override names the field
            print(f'inference_rules: rule {name}: {exc}', file=sys.stderr)
            return 2
        for task, obs in observations:
            root = wm.encode_observation(obs)
            decoded = wm.decoded_objects
            with UpdateRecorder() as rec:
                t = time.process_time()
                plan = LatentRRT(wm, task, masker.table.names,
                                 RRTConfig(max_samples=args.samples, max_seconds=600.0, seed=1)).plan(root)
                cpu = time.process_time() - t
            lengths = np.concatenate(rec.lengths) * 1000 if rec.lengths else np.zeros(0)
            row = {'rule': name, 'overrides': overrides, 'seed': task.name, 'expansions': plan.expansions,
                   'expansions_per_cpu_second': plan.expansions / cpu,
                   'decoded_per_expansion': (wm.decoded_objects - decoded) / plan.expansions,
                   'updates': len(lengths),
                   'update_mm_quantiles_10_25_50_75_90': np.quantile(lengths, [0.1, 0.25, 0.5, 0.75, 0.9]).round(
                       2).tolist() if len(lengths) else [],
                   'updates_below_1mm': float((lengths < 1).mean()) if len(lengths) else 0.0,
                   'solved': plan.solved, 'cost': plan.cost, 'path_steps': len(plan.actions)}
            rows.append(row)
            print(f"{name:>12} {task.name}: {row['expansions_per_cpu_second']:.0f} expansions/CPU-s, "
                  f"{row['decoded_per_expansion']:.2f} decoded/expansion, {row['updates']} updates "
                  f"({100 * row['updates_below_1mm']:.0f} % < 1 mm), solved {plan.solved}, cost {plan.cost}",
                  flush=True)
    result = {'command': ' '.join(['python', 'benchmarks/planner/inference_rules.py', *(argv or sys.argv[1:])]),
              'machine': {**machine_info(), 'torch_threads': args.threads, 'native_bf16': native_bf16()},
              'rows': rows}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
