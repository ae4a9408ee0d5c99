#!/usr/bin/env python3
"""Where an open-loop rollout loses a box: each object's true and predicted center, step by step.

``evaluate --rollouts-only`` averages the center-of-mass error over episodes; a mean dominated by one
bad episode says little about why. This replays one recorded episode (or every episode of a folder
whose error at ``--steps`` exceeds ``--min-error``) the way ``evaluate`` does — encode the first frame,
step the dynamics over the recorded pusher motions — and prints, per step, every object's true xy
center (simulator) and the model's, in cm, with the per-box error and the summed true motion. A box
the model leaves behind shows as an error that grows while its true motion does; a box that leaves
the pusher's line first shows a direction error in the first steps of a push. ``--json`` also writes
the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from nerfdyn_common.clean_stop import stops_cleanly


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='episode_trace', description=__doc__.split('\n\n')[0])
    p.add_argument('--data', nargs='+', required=True, help='recorded bags or folders of bags')
    p.add_argument('--autoencoder', help='autoencoder checkpoint (default: the shipped one)')
    p.add_argument('--dynamics', help='dynamics checkpoint (default: the shipped full model)')
    p.add_argument('--steps', type=int, default=20, help='rollout length (default 20)')
    p.add_argument('--min-error', type=float, default=0.0,
                   help='only episodes whose mean box error at --steps is at least this (cm; default 0: all)')
    p.add_argument('--every', type=int, default=1, help='print every n-th step (default 1)')
    p.add_argument('--json', help='also write the traces to this JSON file')
    p.add_argument('--threads', type=int, default=1)
    return p


@stops_cleanly('episode_trace')
def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.steps < 1 or args.every < 1:
        parser.error('--steps and --every must be >= 1')
    from nerfdyn_model.checkpoint import (
        CheckpointError,
        default_checkpoint,
        default_dynamics_checkpoint,
        load_checkpoint,
        load_dynamics,
    )
    from nerfdyn_model.data import find_bags, scene_frames
    from nerfdyn_model.rollout_eval import rollout_episode
    from nerfdyn_model.world_model import WorldModel
    from nerfdyn_perception.masks import Masker, load_object_table

    torch.set_num_threads(args.threads)
    try:
        ae, _ = load_checkpoint(Path(args.autoencoder) if args.autoencoder else default_checkpoint(), bf16=False)
        net, _ = load_dynamics(Path(args.dynamics) if args.dynamics else default_dynamics_checkpoint('full'))
        bags = find_bags(args.data)
    except (CheckpointError, FileNotFoundError) as exc:
        print(f'episode_trace: {exc}', file=sys.stderr)
        return 2
    ae.eval()
    model = WorldModel(ae, net)
    masker = Masker(load_object_table())
    pusher = masker.table.pusher_label
    traces = []
    for bag in bags:
        frames = scene_frames(bag, ae.cfg, masker)
        if len(frames) <= args.steps:
            continue
        ro = rollout_episode(model, frames, pusher, args.steps, image_every=10 ** 9)
        if len(ro.states) <= args.steps or not ro.com_error_cm[args.steps] >= args.min_error:
            continue
        labels = list(frames[0].object_labels)
        names = [masker.table.names[k - 1] for k in labels]
        start = frames[0].gt_centers[:, :2] * 100     # (m, 2), in the order of ``labels``
        steps = []
        for t, state in enumerate(ro.states):
            rows = {}
            for i, k in enumerate(labels):
                if k not in frames[t].object_labels:
                    continue
                true = frames[t].gt_centers[frames[t].object_labels.index(k)][:2] * 100
                pred = state.com.numpy()[i][:2] * 100
                rows[names[i]] = {'true_cm': true.round(2).tolist(), 'model_cm': pred.round(2).tolist(),
                                  'error_cm': round(float(np.linalg.norm(pred - true)), 2),
                                  'true_motion_cm': round(float(np.linalg.norm(true - start[i])), 2)}
            steps.append(rows)
        traces.append({'bag': str(bag), 'error_cm': round(float(ro.com_error_cm[args.steps]), 3), 'steps': steps})
        print(f'{bag.name}: mean box error at step {args.steps} {ro.com_error_cm[args.steps]:.2f} cm '
              f'({names[labels.index(pusher)] if pusher in labels else "no pusher"} is the pusher)')
        for t in range(0, len(steps), args.every):
            cells = [f'{n[:7]:>7} {r["true_cm"][0]:6.1f},{r["true_cm"][1]:6.1f} | {r["model_cm"][0]:6.1f},'
                     f'{r["model_cm"][1]:6.1f} ({r["error_cm"]:4.1f})' for n, r in steps[t].items()]
            print(f'  {t:3d}  ' + '   '.join(cells))
    if not traces:
        print(f'episode_trace: no episode of {args.steps}+ steps with an error >= {args.min_error} cm')
    if args.json:
        Path(args.json).write_text(json.dumps({'steps': args.steps, 'episodes': traces}, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
