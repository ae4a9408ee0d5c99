#!/usr/bin/env python3
"""Does a pusher template encoded far away predict pushes as well as one encoded where the pusher is?

The planner puts the pusher node where the robot has it (``WorldModel.place_pusher``), taking the
pusher's latent from a template: an earlier observation's stored feature volume, warped by the offset
(T(q)). This measures what the template's distance costs. For each 1-box task (``random_task(1, seed)``)
in the simulator the pusher drives from its start to 5 cm behind the box, on the start→box line, and
the state is encoded there; the model then predicts 6 pushes of 1.9 cm through the box with the pusher
placed (a) with this view's own template and (b) with the template of the start view (as far away as
the pusher drove). Both predictions are compared with the box's true displacement in the simulator;
the summary also has the median ratio of the predicted (own template) to the true displacement, which
shows whether a dynamics model under-predicts sustained pushes (``--dynamics`` picks the checkpoint).
It also has the pusher–box center distance during the pushes, in the model (own template) and on the
table, after each push from the second on (the first closes the gap): where the model's pusher sits
closer to the box than the real contact distance, the pusher sinks into the box in the model.
Writes benchmarks/planner/results/template_distance.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from nerfdyn_common.clean_stop import stops_cleanly

OUT = Path(__file__).resolve().parent / 'results' / 'template_distance.json'
STEP = 0.019
PUSHES = 6
BEHIND = 0.05


def measure(model, masker, seed: int) -> dict:
    from nerfdyn_planner.plan_benchmark import observation_from_cell
    from nerfdyn_planner.tasks import random_task
    from nerfdyn_sim.cameras import RigConfig
    from nerfdyn_sim.cell import CellConfig, PushingCell

    with PushingCell(CellConfig(), RigConfig(width=64, height=64)) as cell:
        cell.build(random_task(1, seed).to_scene())
        start_state = model.encode_observation(observation_from_cell(cell, masker, 0))
        p0 = cell.pusher_target
        box = cell.object_poses()[0, :2]
        u = (box - p0[:2]) / np.linalg.norm(box - p0[:2])
        p1 = box - BEHIND * u
        n = int(np.ceil(np.linalg.norm(p1 - p0[:2]) / STEP))
        for k in range(1, n + 1):                       # free motion up to the box
            xy = p0[:2] + (p1 - p0[:2]) * k / n
            cell.command_pusher([xy[0], xy[1], p0[2]])
        state = model.encode_observation(observation_from_cell(cell, masker, 1))
        here = cell.pusher_target[:2]
        own = model.place_pusher(state, here, state.pusher_model)
        far = model.place_pusher(state, here, start_state.pusher_model)
        box_node = next(i for i in range(len(state.labels)) if i != state.pusher)
        box_start = cell.object_poses()[0, :2].copy()
        actions = np.repeat((STEP * u)[None], PUSHES, axis=0)
        predicted, model_gap = {}, []
        for name, placed in (('own', own), ('far', far)):
            path = model.rollout(placed, actions)
            predicted[name] = (path[-1].com[box_node, :2] - path[0].com[box_node, :2]).numpy()
            if name == 'own':
                model_gap = [float((s.com[s.pusher, :2] - s.com[box_node, :2]).norm()) for s in path[2:]]
        true_gap = []
        for k, a in enumerate(actions):
            t = cell.pusher_target
            cell.command_pusher([t[0] + a[0], t[1] + a[1], t[2]])
            if k >= 1:
                true_gap.append(float(np.linalg.norm(cell.pusher_pose()[:2] - cell.object_poses()[0, :2])))
        true = cell.object_poses()[0, :2] - box_start
    return {'seed': seed, 'template_distance_m': float(np.linalg.norm(here - p0[:2])),
            'true_displacement_m': float(np.linalg.norm(true)),
            **{f'{k}_template_error_m': float(np.linalg.norm(v - true)) for k, v in predicted.items()},
            **{f'{k}_template_displacement_m': float(np.linalg.norm(v)) for k, v in predicted.items()},
            'pusher_latent_difference': float((own.latents[own.pusher] - far.latents[far.pusher]).norm()),
            'model_contact_distance_m': float(np.median(model_gap)),
            'true_contact_distance_m': float(np.median(true_gap))}


@stops_cleanly('template_distance')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--tasks', type=int, default=20, help='1-box tasks (seeds first-seed..)')
    p.add_argument('--first-seed', type=int, default=0)
    p.add_argument('--threads', type=int, default=1)
    p.add_argument('--autoencoder', help='autoencoder checkpoint (default: the shipped one)')
    p.add_argument('--dynamics', help='dynamics checkpoint (default: the shipped full model)')
    p.add_argument('--inference-dilation', type=int,
                   help="occupancy grids dilated by this many voxels when A is estimated (default: the checkpoint's)")
    p.add_argument('--out', default=str(OUT))
    args = p.parse_args(argv)
    if args.inference_dilation is not None and args.inference_dilation < 0:
        p.error('--inference-dilation must be >= 0')
    torch.set_num_threads(args.threads)
    from nerfdyn_model.world_model import WorldModel
    from nerfdyn_perception.masks import Masker, load_object_table

    model = WorldModel.load(args.autoencoder, args.dynamics, **(
        {} if args.inference_dilation is None else {'inference_dilation': args.inference_dilation}))
    masker = Masker(load_object_table())
    rows = []
    for seed in range(args.first_seed, args.first_seed + args.tasks):
        rows.append(measure(model, masker, seed))
        r = rows[-1]
        print(f"seed {seed}: template {100 * r['template_distance_m']:.1f} cm away, box moved "
              f"{100 * r['true_displacement_m']:.1f} cm, error {100 * r['own_template_error_m']:.2f} cm (own) / "
              f"{100 * r['far_template_error_m']:.2f} cm (far)", flush=True)
    own = np.array([r['own_template_error_m'] for r in rows])
    far = np.array([r['far_template_error_m'] for r in rows])
    ratio = np.array([r['own_template_displacement_m'] / r['true_displacement_m'] for r in rows
                      if r['true_displacement_m'] > 0.01])
    summary = {'tasks': len(rows), 'autoencoder': args.autoencoder or 'shipped',
               'dynamics': args.dynamics or 'shipped full', 'inference_dilation': model.dyn.cfg.inference_dilation,
               'own_template_error_mean_m': float(own.mean()),
               'own_displacement_ratio_median': float(np.median(ratio)) if len(ratio) else None,
               'far_template_error_mean_m': float(far.mean()), 'own_template_error_median_m': float(np.median(own)),
               'far_template_error_median_m': float(np.median(far)), 'far_worse': int((far > own).sum()),
               'model_contact_distance_median_m': float(np.median([r['model_contact_distance_m'] for r in rows])),
               'true_contact_distance_median_m': float(np.median([r['true_contact_distance_m'] for r in rows]))}
    out = {'pushes': PUSHES, 'step_m': STEP, 'behind_m': BEHIND, 'summary': summary, 'rows': rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))
    print(json.dumps(summary, indent=2))
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
