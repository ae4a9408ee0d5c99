"""``plan_benchmark``: closed-loop box sorting in the simulator (paper Table 1), no ROS.

Each task (``random_task(n, seed)``) is built in a PushingCell; every cycle renders the four cameras,
masks them with the perception color thresholds, and runs the same ``PlanningSession.cycle`` as
planner_node (encode → MPC/LS-RRT → safety envelope → command), then executes the command in the
simulator. Only the benchmark reads ground truth, to decide success after the loop ends. Configs:
``full`` (LS-RRT, the full model), ``dense`` (LS-RRT, the dense-A model) and ``control_tree``
(random node selection, the full model). Writes ``plan_benchmark.json`` and ``plan_benchmark.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from nerfdyn_common.clean_stop import stops_cleanly, write_text_atomic
from nerfdyn_planner import budget as B
from nerfdyn_planner.tasks import BOX_ORDERS

CONFIGS = {'full': ('full', 'nearest'), 'dense': ('dense', 'nearest'), 'control_tree': ('full', 'random')}
DEFAULT_OUT = Path(__file__).resolve().parent.parent / 'benchmarks'
# the planner options a run may set (None: the library's default), by the config they go to
RRT_OPTIONS = ('steer', 'progress_quantile', 'push_rollouts', 'push_rollout_steps', 'contact_tolerance', 'step_cost',
               'shortcut', 'border_slack', 'border_drift', 'stuck_pushed_only', 'moving_margin', 'push_detour',
               'chain_guard', 'placed_guard')
SESSION_OPTIONS = ('place_pusher', 'goal_margin', 'hold_margin', 'box_order')
MPC_OPTIONS = ('action_noise', 'pusher_weight', 'reuse_plan', 'replan_threshold', 'border_replan')
# task budgets (nerfdyn_planner.budget), and the record's 'end' for the budget that ended a task
BUDGET_OPTIONS = ('max_pushes', 'pushes_per_box', 'plans_per_box', 'max_task_seconds', 'task_seconds_per_box')
OFF_WHEN_ZERO = ('max_failed_executions', *BUDGET_OPTIONS[1:])
BUDGET_ENDS = {B.PUSHES: 'push_budget', B.PLANS: 'no_plan', B.SECONDS: 'time_budget',
               B.FAILED_EXECUTIONS: 'execution_failed'}
# options whose flag is not their field's name (MPCConfig.pusher_weight is not RRTConfig.pusher_weight)
FLAG_NAMES = {'pusher_weight': 'tracking-pusher-weight'}


def observation_from_cell(cell, masker, stamp_ns: int):
    """The MultiViewObservation planner_node would get from sim_node + mask_node."""
    from nerfdyn_perception.observation import MultiViewObservation

    images = cell.render()
    table = masker.table
    return MultiViewObservation(stamp_ns, images, masker.labels(images),
                                np.stack([c.projection for c in cell.cameras]),
                                tuple(f'cam{i}' for i in range(len(cell.cameras))), table.names, table.roles)


def run_task(model, config: str, n: int, seed: int, args) -> dict:
    """One closed-loop episode; returns its record."""
    import torch  # noqa: F401  (threads are set by the caller)

    from nerfdyn_perception.masks import Masker, load_object_table
    from nerfdyn_planner.budget import BudgetConfig
    from nerfdyn_planner.mpc import NO_ACTION_FOUND, MPCConfig
    from nerfdyn_planner.rrt import RRTConfig
    from nerfdyn_planner.safety import EnvelopeConfig
    from nerfdyn_planner.session import PlanningSession
    from nerfdyn_planner.tasks import random_task, simulator

    RigConfig = simulator('cameras').RigConfig
    CellConfig, PushingCell = simulator('cell').CellConfig, simulator('cell').PushingCell

    _, selection = CONFIGS[config]
    task = random_task(n, seed)
    masker = Masker(load_object_table())
    rrt = RRTConfig(max_samples=args.max_samples, max_seconds=args.max_seconds, node_selection=selection,
                    seed=seed, batch=args.batch, **_given(args, *RRT_OPTIONS))
    clock = {'now': 0.0}
    mpc = MPCConfig(max_replans=args.max_replans, max_failed_executions=args.max_failed_executions,
                    **_given(args, *MPC_OPTIONS))
    budget = BudgetConfig(**{k: getattr(args, k) for k in BUDGET_OPTIONS})
    # the in-process cell executes each command before the next is computed: no speed limit to keep
    session = PlanningSession(model, task, masker.table.names, rrt, mpc, EnvelopeConfig(limit_speed=False),
                              clock=lambda: clock['now'], budget=budget, **_given(args, *SESSION_OPTIONS))
    t0 = time.monotonic()
    pushes, status, reason = 0, 'timeout', None
    empty_plans = 0                    # plans whose tree found nothing better than its root
    trace: list[dict] = []
    with PushingCell(CellConfig(), RigConfig(width=args.image_size, height=args.image_size)) as cell:
        cell.build(task.to_scene())
        session.set_pusher_position(cell.pusher_target)
        sim_time = 0.0
        for _ in range(args.max_cycles):
            obs = observation_from_cell(cell, masker, int(sim_time * 1e9))
            clock['now'] = sim_time        # the simulated world waits while we compute
            res = session.cycle(obs, now_s=sim_time, observation_stamp_s=sim_time)
            empty_plans += res.reason == NO_ACTION_FOUND
            if args.trace:
                poses = cell.object_poses()
                trace.append({'status': res.status, 'reason': res.reason, 'command': _list(res.command),
                              'model_centers': {k: _list(v[:2]) for k, v in res.centers.items()},
                              'true_centers': {o.name: _list(poses[i, :2]) for i, o in enumerate(cell.scene.objects)},
                              'pusher': _list(cell.pusher_pose()[:2]), 'pusher_error': res.pusher_error,
                              'deviation': res.decision.deviation if res.decision else None,
                              'plan_index': res.decision.plan_index if res.decision else None,
                              **({'plan_com_path': np.round(res.decision.plan.com_path, 4).tolist()}
                                 if res.status == 'replanned' else {})})
            if res.status == 'done':
                status = 'done'
                break
            if res.command is None:
                # a search that found no action at all is tried again (next seed) while plans remain, as
                # planner_node does; the task ends when one of its budgets is spent
                if res.budget_spent is not None:
                    status, reason = BUDGET_ENDS[res.budget_spent], res.reason
                    break
                continue
            step = cell.command_pusher(res.command)
            if not step.accepted:
                status, reason = 'sim_rejected', step.reason
                break
            pushes += 1
            sim_time += 0.25
            if cell.objects_outside_workspace():
                status, reason = 'object_left_workspace', ','.join(cell.objects_outside_workspace())
                break
            spent = session.budget.spent(session.pushes, session.task_seconds)
            if spent is not None:              # (the next cycle would say so, after one more render)
                status = BUDGET_ENDS[spent]
                break
        poses = cell.object_poses()
        truth = {o.name: poses[i, :2] for i, o in enumerate(cell.scene.objects)}
    summary = session.summary()
    first = summary['plans'][0] if summary['plans'] else {}
    return {
        'config': config, 'objects': n, 'seed': seed, 'success': bool(task.solved(truth)),
        'boxes_placed': sum(bool(g.contains(truth[name])) for name, g in task.goals.items() if name in truth),
        'model_says_done': status == 'done', 'end': status, 'reason': reason, 'pushes': pushes,
        'replans': summary['replans'], 'failed_executions': summary['failed_executions'],
        'budget': summary['budget'], 'planning_seconds': summary['planning_seconds'],
        'first_plan_solved': bool(first.get('solved', False)), 'first_plan_tree_size': first.get('tree_size'),
        'tree_sizes': [p['tree_size'] for p in summary['plans']],
        'empty_plans': empty_plans,
        'expansions': sum(p['expansions'] for p in summary['plans']),
        'expansion_seconds': sum(p['seconds'] for p in summary['plans']),
        'wall_seconds': time.monotonic() - t0, 'envelope': summary['envelope'],
        **({'trace': trace, 'goals': {k: g.to_dict() for k, g in task.goals.items()}} if args.trace else {}),
    }


def _given(args, *names: str) -> dict:
    """The planner options set on the command line (None: the library's own default)."""
    return {n: getattr(args, n) for n in names if getattr(args, n) is not None}


def _list(x) -> list | None:
    return None if x is None else [round(float(v), 4) for v in np.asarray(x).reshape(-1)]


def aggregate(rows: list[dict]) -> dict:
    def med(values):
        values = [v for v in values if v is not None]
        return float(np.median(values)) if values else None

    solved_trees = [r['first_plan_tree_size'] for r in rows if r['first_plan_solved']]
    exp = sum(r['expansions'] for r in rows)
    secs = sum(r['expansion_seconds'] for r in rows)
    return {
        'tasks': len(rows),
        'success_rate': float(np.mean([r['success'] for r in rows])) if rows else None,
        # boxes in their regions at the end, per task (rows from before it was recorded lack it)
        'mean_boxes_placed': float(np.mean(placed)) if (placed := [r['boxes_placed'] for r in rows
                                                                   if 'boxes_placed' in r]) else None,
        'first_plan_solved_rate': float(np.mean([r['first_plan_solved'] for r in rows])) if rows else None,
        'median_tree_size': med(solved_trees),
        'median_planning_seconds': med([r['planning_seconds'] for r in rows]),
        'expansions_per_second': exp / secs if secs > 0 else None,
        'median_pushes': med([r['pushes'] for r in rows]),
        'median_pushes_successful': med([r['pushes'] for r in rows if r['success']]),
        'ends': {e: sum(r['end'] == e for r in rows) for e in sorted({r['end'] for r in rows})},
        # solved on the table though the model never said done (the task ended at a budget)
        'solved_at_a_budget': sum(r['success'] and r['end'] != 'done' for r in rows),
        # plans that found nothing better than their root, of all plans (None when a row from before it was
        # recorded is among them)
        'empty_plan_share': sum(r['empty_plans'] for r in rows) / max(sum(r['replans'] for r in rows), 1)
        if rows and all('empty_plans' in r for r in rows) else None,
    }


def markdown(summary: dict, args: dict, commands: list[str]) -> str:
    lines = ['| config | objects | tasks | success | boxes placed | median tree size (first plan solved) | '
             'median planning s | expansions/s | median pushes |', '|---|---|---|---|---|---|---|---|---|']
    for config, per in summary.items():
        for n, s in per.items():
            tree = f"{s['median_tree_size']:.0f} ({s['first_plan_solved_rate'] * 100:.0f} %)" \
                if s['median_tree_size'] is not None else f"NS ({s['first_plan_solved_rate'] * 100:.0f} %)"
            eps = f"{s['expansions_per_second']:.0f}" if s['expansions_per_second'] else '-'
            placed = f"{s['mean_boxes_placed']:.2f} of {n}" if s.get('mean_boxes_placed') is not None else '-'
            lines.append(f"| {config} | {n} | {s['tasks']} | {s['success_rate'] * 100:.0f} % | {placed} | {tree} | "
                         f"{s['median_planning_seconds']:.1f} | {eps} | {s['median_pushes']:.0f} |")
    lines.append('')
    lines.append(f"Budgets per plan: {args['max_samples']} samples or {args['max_seconds']:g} s; per task: "
                 f"{describe_budgets(args)}; {args['image_size']}×{args['image_size']} cameras. Commands:")
    lines.append('')
    lines += [f'    {c}' for c in commands]
    return '\n'.join(lines) + '\n'


def describe_budgets(args: dict) -> str:
    """The per-task budgets of a run's arguments in words (runs from before an option existed lack it)."""
    def either(per_box: str, fixed: str, unit: str) -> str | None:
        if args.get(per_box):   # the fixed budget is its floor
            return f'{args[per_box]:g} {unit} per box' + (f' (at least {args[fixed]:g})' if args.get(fixed) else '')
        return f'{args[fixed]:g} {unit}' if args.get(fixed) else None

    parts = [either('pushes_per_box', 'max_pushes', 'pushes'), either('plans_per_box', 'max_replans', 'plans'),
             either('task_seconds_per_box', 'max_task_seconds', 's')]
    if args.get('max_failed_executions'):
        parts.append(f"{args['max_failed_executions']} failed executions")
    return 'at most ' + ', '.join(p for p in parts if p)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='plan_benchmark', description=__doc__.split('\n\n')[0])
    p.add_argument('--objects', type=int, nargs='+', default=[1, 2, 4])
    p.add_argument('--tasks', type=int, default=10, help='tasks per object count (seeds first-seed..)')
    p.add_argument('--first-seed', type=int, default=0)
    p.add_argument('--configs', nargs='+', default=list(CONFIGS), choices=list(CONFIGS))
    p.add_argument('--max-samples', type=int, default=3000, help='LS-RRT tree size budget per plan')
    p.add_argument('--max-seconds', type=float, default=60.0, help='LS-RRT time budget per plan')
    p.add_argument('--batch', type=int, default=16, help='expansions per batched model call')
    p.add_argument('--steer', type=float, help='LS-RRT: probability that an action is steered (around, behind and '
                                               "through an object); default: RRTConfig's")
    p.add_argument('--progress-quantile', type=float,
                   help="LS-RRT: goal-biased targets start from the lowest-cost nodes within this quantile of "
                        "distance to the goals (1: any of the lowest cost); default: RRTConfig's")
    p.add_argument('--push-rollouts', type=int,
                   help='LS-RRT: greedy push sequences rolled out in the model before the search, the best seeding '
                        "the tree (0: off, the paper's search); default: RRTConfig's")
    p.add_argument('--push-rollout-steps', type=int,
                   help="LS-RRT: the longest greedy push sequence, per object to push; default: RRTConfig's")
    p.add_argument('--contact-tolerance', type=float,
                   help="LS-RRT steering: a pusher at an object's back within this (m) of the push line keeps pushing, "
                        "aimed back onto the line (0: it backs off to re-align); default: RRTConfig's")
    p.add_argument('--step-cost', type=float,
                   help="LS-RRT: an unsolved plan ends where distance to the goals + this (m) per step is least; "
                        "default: RRTConfig's")
    p.add_argument('--shortcut', action=argparse.BooleanOptionalAction,
                   help="LS-RRT: straighten the plan's free-space pusher moves; default: RRTConfig's")
    p.add_argument('--border-drift', action=argparse.BooleanOptionalAction,
                   help="LS-RRT: keep a child whose border violation grows no more than its parent's zero-action "
                        "child's (the model's drift of resting boxes); default: RRTConfig's")
    p.add_argument('--stuck-pushed-only', action=argparse.BooleanOptionalAction,
                   help="LS-RRT: a search stuck at its root searches again with the dynamics' pushed_only rule (a "
                        "box moves only through contacts from the pusher); default: RRTConfig's")
    p.add_argument('--border-slack', type=float,
                   help='LS-RRT: with objects observed past the border margin, nodes may have this much (m) more '
                        "summed border violation than the observation (0: never more than the parent's); "
                        "default: RRTConfig's")
    p.add_argument('--moving-margin', type=float,
                   help='LS-RRT: an object a step moves is kept this much (m) further from the border than the '
                        "border margin (0: off); default: RRTConfig's")
    p.add_argument('--chain-guard', action=argparse.BooleanOptionalAction,
                   help='LS-RRT: a step may not bring a box that another box shoves into the border band, had '
                        'the pushes gone on fully through their contacts, summed along the plan; '
                        "default: RRTConfig's")
    p.add_argument('--placed-guard', action=argparse.BooleanOptionalAction,
                   help='LS-RRT: a step may not take a box out of its goal region by shoving it with another box '
                        "further than the model predicts (chain-guard's summed shoves); default: RRTConfig's")
    p.add_argument('--push-detour', action=argparse.BooleanOptionalAction,
                   help="LS-RRT: push rollouts take a box round another lying across its straight line to its "
                        "goal; default: RRTConfig's")
    p.add_argument('--place-pusher', action=argparse.BooleanOptionalAction,
                   help="put the pusher node where the robot has it, not where the images put it; default: "
                        "PlanningSession's (on)")
    p.add_argument('--action-noise', type=float,
                   help="MPC: direction noise (rad) of the tracking sequences; default: MPCConfig's")
    p.add_argument('--tracking-pusher-weight', type=float, dest='pusher_weight', metavar='W',
                   help="MPC: weight of the pusher against the boxes when a tracking sequence is scored against "
                        "the plan's next centers; default: MPCConfig's")
    p.add_argument('--reuse-plan', action=argparse.BooleanOptionalAction,
                   help="MPC: a replan starts from the rest of the old plan; default: MPCConfig's (on)")
    p.add_argument('--replan-threshold', type=float,
                   help="MPC: replan when an observed center is this far (m) from the plan's; default: MPCConfig's")
    p.add_argument('--border-replan', type=float,
                   help='MPC: replan when an object has come this much (m) further into the border band than the '
                        "plan expected (0 = off); default: MPCConfig's")
    p.add_argument('--hold-margin', type=float,
                   help="while another object is out, one the model has this far (m) inside its region counts as "
                        "placed (its region is shrunk by this, not goal_margin); default: PlanningSession's")
    p.add_argument('--box-order', choices=BOX_ORDERS,
                   help="which boxes a plan is for: 'together' (all at once, the paper's) or 'nearest_first' (one "
                        "at a time, nearest its region first, the placed ones held); default: PlanningSession's")
    p.add_argument('--goal-margin', type=float,
                   help="plan for goal regions shrunk by this much (m) on each side; default: PlanningSession's")
    p.add_argument('--max-pushes', type=int, default=60, help='pusher commands per task (0: no limit)')
    p.add_argument('--pushes-per-box', type=int, default=0,
                   help='pusher commands per box the task places (replaces --max-pushes; 0: not used)')
    p.add_argument('--max-cycles', type=int, default=120, help='planning cycles per task')
    p.add_argument('--max-replans', type=int, default=8, help='plans (LS-RRT searches) per task')
    p.add_argument('--plans-per-box', type=int, default=0,
                   help='plans per box the task places (replaces --max-replans; 0: not used)')
    p.add_argument('--max-task-seconds', type=float, default=0.0, help='wall time per task (0: no limit)')
    p.add_argument('--task-seconds-per-box', type=float, default=0.0,
                   help='wall time per box the task places (replaces --max-task-seconds; 0: not used)')
    p.add_argument('--max-failed-executions', type=int, default=0,
                   help="a task fails once its plan failed to execute this many times (the paper's Table 1: 10; "
                        '0: no limit)')
    p.add_argument('--image-size', type=int, default=64)
    p.add_argument('--autoencoder', help='autoencoder checkpoint (default: shipped)')
    p.add_argument('--dynamics-full', help='full dynamics checkpoint (default: shipped)')
    p.add_argument('--dynamics-dense', help='dense-A dynamics checkpoint (default: shipped)')
    p.add_argument('--inference-dilation', type=int,
                   help="the full model's occupancy grids dilated by this many voxels when A is estimated in the "
                        "search (training dilates by 1; default: the checkpoint's, 0 as in the paper)")
    p.add_argument('--dilate-pusher-only', action=argparse.BooleanOptionalAction,
                   help="with --inference-dilation: only the pusher's contacts are read from the dilated grids, the "
                        "boxes' among themselves undilated (default: the checkpoint's, off)")
    p.add_argument('--dilate-moved-only', action=argparse.BooleanOptionalAction,
                   help="with --inference-dilation: only the contacts of boxes the step has moved so far are read "
                        "from the dilated grids (a pushed chain of boxes), the rest undilated (default: the "
                        "checkpoint's, off)")
    p.add_argument('--adjacency', choices=('estimated', 'once'),
                   help="the full model's A in the search: 'estimated' again at every message-passing step from "
                        "the undilated grids (the paper), 'once' per step from the grids dilated as in training "
                        "(default: the checkpoint's)")
    p.add_argument('--still-distance', type=float, metavar='M',
                   help="the full model keeps a node in place whose update would move it less than this (m) in "
                        "the plane (the dynamics' still_distance rule; default: the checkpoint's, 0 = off as in "
                        "the paper)")
    p.add_argument('--pushed-only', action=argparse.BooleanOptionalAction,
                   help="the full model moves a box only through a chain of contacts from the pusher (the dynamics' "
                        "pushed_only rule; default: the checkpoint's, off as in the paper)")
    p.add_argument('--threads', type=int, default=1)
    p.add_argument('--bf16', choices=('off', 'on', 'auto'), default='off',
                   help="the GNN and the occupancy decoding in bf16 ('auto': where the CPU has AVX512-BF16 or AMX)")
    p.add_argument('--out', default=str(DEFAULT_OUT), help='folder for plan_benchmark.json / .md')
    p.add_argument('--trace', action='store_true', help='store every cycle (model vs true centers) in the JSON')
    p.add_argument('--merge', nargs='+', metavar='DIR', help='only merge the plan_benchmark.json of these runs')
    p.add_argument('--keep-traces', choices=('all', 'failed'), default='all',
                   help="with --merge: keep every task's trace, or only the failed tasks' ones and without the "
                        "planned paths (plan_com_path; what the committed reports keep: a full 4-box trace is MBs)")
    p.add_argument('--quiet', action='store_true')
    return p


def summarize(rows: list[dict]) -> dict:
    """config → object count → aggregate, for the configs and counts present in ``rows``."""
    configs = [c for c in CONFIGS if any(r['config'] == c for r in rows)]
    return {c: {str(n): aggregate([r for r in rows if r['config'] == c and r['objects'] == n])
                for n in sorted({r['objects'] for r in rows if r['config'] == c})} for c in configs}


def prune_traces(rows: list[dict]) -> list[dict]:
    """The task records with the traces of successful tasks dropped and the planned paths taken out of
    the rest (the copies only; ``rows`` is not changed)."""
    out = []
    for row in rows:
        row = dict(row)
        if 'trace' in row:
            if row['success']:
                del row['trace']
            else:
                row['trace'] = [{k: v for k, v in cycle.items() if k != 'plan_com_path'} for cycle in row['trace']]
        out.append(row)
    return out


def merge(paths: list[str], out: Path, keep_traces: str = 'all') -> int:
    """Combine the JSON of several runs (e.g. one per config, run in parallel) into one report; with
    ``keep_traces='failed'`` only the failed tasks keep their traces (:func:`prune_traces`)."""
    loaded = [json.loads((Path(p) / 'plan_benchmark.json').read_text()) for p in paths]
    rows = [t for r in loaded for t in r['tasks']]
    if keep_traces == 'failed':
        rows = prune_traces(rows)
    keep = ('args', 'seconds', 'machine', 'dynamics', 'weights_sha256')
    # a merged report merges again: its runs count one by one
    runs = [run for r in loaded for run in (r['runs'] if 'runs' in r else [{k: r[k] for k in keep if k in r}])]
    merged_from = [m for p, r in zip(paths, loaded, strict=True) for m in r.get('merged_from', [p])]
    result = {'merged_from': merged_from, 'runs': runs, 'summary': summarize(rows), 'tasks': rows}
    out.mkdir(parents=True, exist_ok=True)
    (out / 'plan_benchmark.json').write_text(json.dumps(result, indent=2))
    commands = [' '.join(['plan_benchmark', *_argv_of(r['args'])]) for r in runs]
    (out / 'plan_benchmark.md').write_text(markdown(result['summary'], runs[0]['args'], commands))
    print(markdown(result['summary'], runs[0]['args'], commands))
    return 0


def _argv_of(a: dict) -> list[str]:
    keys = ('objects', 'tasks', 'first_seed', 'configs', 'max_samples', 'max_seconds', 'max_replans', 'max_pushes',
            'max_cycles', 'max_failed_executions', *BUDGET_OPTIONS[1:], *RRT_OPTIONS, *SESSION_OPTIONS, *MPC_OPTIONS,
            'autoencoder', 'dynamics_full', 'dynamics_dense', 'inference_dilation', 'pushed_only',
            'dilate_pusher_only', 'dilate_moved_only', 'adjacency', 'still_distance')   # not shipped
    out = []
    for k in keys:
        if a.get(k) is None or (k in OFF_WHEN_ZERO and not a[k]):   # runs from before the option existed, or off
            continue
        v, flag = a[k], FLAG_NAMES.get(k, k.replace('_', '-'))
        if isinstance(v, bool):
            out.append(f'--{"" if v else "no-"}{flag}')
            continue
        out += [f'--{flag}', *(map(str, v) if isinstance(v, list) else [str(v)])]
    return out


@stops_cleanly('plan_benchmark')
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.merge:
        return merge(args.merge, Path(args.out), args.keep_traces)
    from nerfdyn_planner.tasks import SimulatorMissing, simulator

    try:
        simulator('cell')          # before the models load: say at once what is missing
    except SimulatorMissing as exc:
        print(f'plan_benchmark: {exc}', file=sys.stderr)
        return 2
    import torch
    from tqdm import tqdm

    from nerfdyn_model.checkpoint import CheckpointError, weights_digest
    from nerfdyn_model.world_model import WorldModel, resolve_bf16

    torch.set_num_threads(args.threads)
    if args.inference_dilation is not None and args.inference_dilation < 0:
        print('plan_benchmark: --inference-dilation must be >= 0', file=sys.stderr)
        return 2
    full = {k: v for k, v in (('inference_dilation', args.inference_dilation), ('pushed_only', args.pushed_only),
                              ('dilate_pusher_only', args.dilate_pusher_only),
                              ('dilate_moved_only', args.dilate_moved_only), ('adjacency', args.adjacency),
                              ('still_distance', args.still_distance))
            if v is not None}
    overrides = {'full': full, 'dense': {}}
    try:
        bf16 = resolve_bf16(args.bf16)
        models = {v: WorldModel.load(args.autoencoder, getattr(args, f'dynamics_{v}'), variant=v, bf16=bf16,
                                     **overrides[v])
                  for v in {CONFIGS[c][0] for c in args.configs}}
    except CheckpointError as exc:
        print(f'plan_benchmark: {exc}', file=sys.stderr)
        return 2
    for model in models.values():
        if model.pairing_warning:
            print(f'plan_benchmark: warning: {model.pairing_warning}', file=sys.stderr)
    # which weights ran, so that a report stays readable after the shipped defaults change
    weights = {'autoencoder': weights_digest(next(iter(models.values())).ae),
               **{f'dynamics_{v}': weights_digest(m.dyn) for v, m in models.items()}}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(c, n, args.first_seed + i) for c in args.configs for n in args.objects for i in range(args.tasks)]
    rows: list[dict] = []
    bar = tqdm(jobs, desc='plan_benchmark', unit='task', disable=args.quiet)
    t0 = time.monotonic()
    command = ' '.join(['plan_benchmark', *(argv if argv is not None else sys.argv[1:])])
    summary = summarize(rows)
    for config, n, seed in bar:
        try:
            row = run_task(models[CONFIGS[config][0]], config, n, seed, args)
        except KeyboardInterrupt:   # the finished tasks are on disk already (written after each)
            bar.close()
            kept = f'the {len(rows)} finished task(s) are in {out / "plan_benchmark.json"}' if rows else \
                'no task had finished'
            print(f'plan_benchmark: stopped in task {config} n={n} seed={seed}; {kept}', file=sys.stderr, flush=True)
            if rows:
                print(markdown(summary, vars(args), [command]))
            raise
        rows.append(row)
        bar.set_postfix(config=config, n=n, ok=sum(r['success'] for r in rows if r['config'] == config and
                                                  r['objects'] == n))
        if not args.quiet:
            tqdm.write(f"{config} n={n} seed={seed}: {'success' if row['success'] else 'failure'} ({row['end']}), "
                       f"{row['pushes']} pushes, {row['replans']} plans, planning {row['planning_seconds']:.1f} s, "
                       f"first tree {row['first_plan_tree_size']}")
        summary = summarize(rows)
        result = {'args': dict(vars(args)), 'command': command, 'seconds': time.monotonic() - t0,
                  'machine': {'cpu_count': os.cpu_count(), 'torch_threads': torch.get_num_threads()},
                  'dynamics': {v: asdict(replace(m.dyn.cfg)) for v, m in models.items()},
                  'weights_sha256': weights, 'summary': summary, 'tasks': rows}
        # after every task: partial results
        write_text_atomic(out / 'plan_benchmark.json', json.dumps(result, indent=2))
        write_text_atomic(out / 'plan_benchmark.md', markdown(summary, vars(args), [command]))
    print(markdown(summary, vars(args), [command]))
    return 0


if __name__ == '__main__':
    sys.exit(main())
