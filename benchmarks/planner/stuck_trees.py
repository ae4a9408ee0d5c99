#!/usr/bin/env python3
"""Why an LS-RRT tree stays at its root: ``plan_benchmark`` with a probe on every plan that ends as a
one-node tree (at most ``--probes``): the root is stepped with one batch of 16 random actions and, per
object, the border violation (m beyond the inner workspace, ``RRTConfig.object_margin``) of the root and of
each child, and how far each object moved (m), are printed to stderr.

    python benchmarks/planner/stuck_trees.py --probes 3 -- --objects 6 --tasks 1 --first-seed 9 \\
        --configs full --max-samples 3000 --max-seconds 20 --pushes-per-box 60 --plans-per-box 6 --quiet

Everything after ``--`` goes to ``plan_benchmark`` (its ``--help`` lists it).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch
from plan_observer import around_each_plan

from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_planner import plan_benchmark
from nerfdyn_planner.rrt import LatentRRT


def probe(rrt: LatentRRT, root, batch: int = 16) -> None:
    """Step ``root`` with ``batch`` random actions; print per-object border violations and motions."""
    pusher = int(root.pusher)
    com = root.com[:, :2].cpu().numpy()

    def violation(c: np.ndarray) -> np.ndarray:
        return rrt.border_violations(c[None], pusher)[0]

    actions = rrt.random_actions(np.repeat(com[None, pusher], batch, 0))
    children = rrt.model.step_batch([root] * batch, torch.as_tensor(actions, dtype=torch.float32))
    print(f'one-node tree: labels {root.labels.tolist()} (pusher index {pusher}), root centers '
          f'{np.round(com, 4).tolist()}, violation per object {np.round(violation(com), 5).tolist()}', file=sys.stderr)
    for a, child in zip(actions, children, strict=True):
        c = child.com[:, :2].cpu().numpy()
        print(f'  action {np.round(a, 4).tolist()}: violation {np.round(violation(c), 5).tolist()}, '
              f'moved {np.round(np.linalg.norm(c - com, axis=1), 4).tolist()}', file=sys.stderr)


@stops_cleanly('stuck_trees')
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ours, theirs = (argv[:argv.index('--')], argv[argv.index('--') + 1:]) if '--' in argv else (argv, [])
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--probes', type=int, default=3, help='probe at most this many one-node trees (default 3)')
    args = p.parse_args(ours)
    probes = {'left': args.probes}

    def probed(search, rrt: LatentRRT, root):
        result = search()
        if result.tree_size == 1 and probes['left'] > 0:
            probes['left'] -= 1
            probe(rrt, root)
        return result

    with around_each_plan(probed):
        return plan_benchmark.main(theirs)


if __name__ == '__main__':
    sys.exit(main())
