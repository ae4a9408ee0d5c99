#!/usr/bin/env python3
"""Why closed-loop tasks fail: a reading of ``plan_benchmark`` traces.

For every failed task that kept its trace (``plan_benchmark --trace``; a merged run keeps the failed ones
with ``--keep-traces failed``) this reports how the task ended, how many of its plans found no action at
all (the tree's best node was its root: ``mpc.py`` "no action found") and which boxes ended *at the
border*: outside their goal region with the true center past the planner's border margin
(``RRTConfig.object_margin`` inside the workspace). There the pusher has no room behind a box to push it
back inwards, so such a box is lost to straight pushes, and the plans made from then on find nothing.
For each such box it gives the step its true center first crossed the margin and whether the pusher was
then touching that box (the box was pushed there) or another one (the box was pushed there by a
neighbour: a chain the model did not predict). It also lists the *knock-outs*: every step at which a box
whose true center was in its goal region left it, with who pushed it out, read the same way.

Reads only the JSON; no model or simulator. Writes JSON and markdown next to ``--out``.

    python benchmarks/planner/failure_causes.py benchmarks/model/results/ship4/closed_loop/plan_benchmark.json \\
        --out benchmarks/planner/results/failure_causes
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_planner.mpc import NO_ACTION_FOUND as EMPTY_PLAN
from nerfdyn_planner.tasks import GoalRegion

TOUCH = 0.07   # m: the box nearest the pusher, its center within this, is taken as the one it touches (boxes are
#   a few cm across, the pusher 3 cm: touching centers lie up to ~6 cm apart, plus the step just moved)


def _inner(workspace: tuple, margin: float) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(workspace[0], float), np.asarray(workspace[1], float)
    return lo + margin, hi - margin


def _past(xy, lo: np.ndarray, hi: np.ndarray) -> bool:
    p = np.asarray(xy, float)
    return bool(np.any(p < lo) or np.any(p > hi))


def _pushed_by(before: dict, name: str) -> str:
    """Who moved box ``name`` in the step after trace entry ``before``: 'pusher' (the pusher's nearest box,
    within TOUCH), 'chain (BOX)' (the pusher touching BOX instead) or 'slid' (touching none)."""
    pusher = np.asarray(before['pusher'])
    gaps = {k: float(np.linalg.norm(np.asarray(v) - pusher)) for k, v in before['true_centers'].items()}
    nearest = min(gaps, key=gaps.get)
    if gaps[nearest] >= TOUCH:
        return 'slid'
    return 'pusher' if nearest == name else f'chain ({nearest})'


def knock_outs(trace: list[dict], regions: dict[str, GoalRegion]) -> list[dict]:
    """Every step at which a box whose true center was in its goal region left it, and who pushed it."""
    out = []
    for i in range(1, len(trace)):
        before, after = trace[i - 1]['true_centers'], trace[i]['true_centers']
        for name, region in regions.items():
            if name in before and name in after and region.contains(before[name]) and \
                    not region.contains(after[name]):
                out.append({'box': name, 'step': i, 'pushed_by': _pushed_by(trace[i - 1], name)})
    return out


def read_task(task: dict, lo: np.ndarray, hi: np.ndarray) -> dict:
    """The failure reading of one task record with a trace (see the module docstring)."""
    trace = task['trace']
    regions = {name: GoalRegion(name, **region) for name, region in task['goals'].items()}
    empty = [i for i, e in enumerate(trace) if e['reason'] == EMPTY_PLAN]
    last = trace[-1]['true_centers']
    border = []
    for name, region in regions.items():
        if name not in last or region.contains(last[name]) or not _past(last[name], lo, hi):
            continue
        crossed = next(i for i, e in enumerate(trace) if _past(e['true_centers'][name], lo, hi))
        border.append({'box': name, 'crossed_at_step': crossed,
                       'pushed_by': _pushed_by(trace[max(crossed - 1, 0)], name),
                       'true_center': [round(float(v), 4) for v in last[name]]})
    return {'config': task['config'], 'objects': task['objects'], 'seed': task['seed'], 'end': task['end'],
            'reason': task['reason'], 'boxes_placed': task['boxes_placed'], 'pushes': task['pushes'],
            'plans': task['replans'], 'empty_plans': len(empty),
            'first_empty_plan_step': empty[0] if empty else None, 'steps': len(trace), 'border_boxes': border,
            'knock_outs': knock_outs(trace, regions)}


def cause(reading: dict) -> str:
    """One word for the table: 'border' (a box ended pressed to the border), 'left workspace', else the end."""
    if reading['end'] == 'object_left_workspace':
        return 'left workspace'
    if reading['border_boxes']:
        return 'border'
    return reading['end']


def markdown(readings: list[dict], source: str, margin: float) -> str:
    lines = [f'Failed tasks of `{source}` (border: outside its region, center past the {margin * 100:g} cm '
             'border margin at the end; "pushed by": who was touching the box in the step it crossed)', '',
             '| config | boxes | seed | end | placed | pushes | plans (found nothing) | border boxes (crossed at '
             'step, pushed by) | knock-outs (pusher / chain / slid) |', '|---|---|---|---|---|---|---|---|---|']
    for r in readings:
        boxes = ', '.join(f"{b['box']} ({b['crossed_at_step']}, {b['pushed_by']})" for b in r['border_boxes']) or '-'
        lines.append(f"| {r['config']} | {r['objects']} | {r['seed']} | {r['end']} | {r['boxes_placed']} | "
                     f"{r['pushes']} | {r['plans']} ({r['empty_plans']}) | {boxes} | {_knock_counts(r)} |")
    counts = Counter((r['config'], r['objects'], cause(r)) for r in readings)
    lines += ['', '| config | boxes | cause | failed tasks |', '|---|---|---|---|']
    lines += [f'| {c} | {n} | {k} | {v} |' for (c, n, k), v in sorted(counts.items())]
    knocks = Counter()
    for r in readings:
        knocks.update((r['config'], r['objects'], _kind(k)) for k in r['knock_outs'])
    lines += ['', '| config | boxes | placed box knocked out by | times (failed tasks) |', '|---|---|---|---|']
    lines += [f'| {c} | {n} | {k} | {v} |' for (c, n, k), v in sorted(knocks.items())]
    return '\n'.join(lines) + '\n'


def _kind(knock_out: dict) -> str:
    """'pusher', 'chain' or 'slid': a knock-out's pushed_by without the chain's box."""
    return knock_out['pushed_by'].split(' ')[0]


def _knock_counts(reading: dict) -> str:
    by = Counter(_kind(k) for k in reading['knock_outs'])
    return f"{by['pusher']} / {by['chain']} / {by['slid']}"


@stops_cleanly('failure_causes')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('runs', nargs='+', help='plan_benchmark.json files (with traces of the failed tasks)')
    p.add_argument('--out', required=True, help='output stem: writes STEM.json and STEM.md')
    p.add_argument('--margin', type=float, default=None,
                   help="border margin (m) inside the workspace; default: RRTConfig's object_margin")
    args = p.parse_args(argv)
    from nerfdyn_common import cell
    from nerfdyn_planner.rrt import RRTConfig
    margin = RRTConfig().object_margin if args.margin is None else args.margin
    lo, hi = _inner(cell.WORKSPACE_XY, margin)
    readings, untraced = [], 0
    for path in args.runs:
        try:
            tasks = json.loads(Path(path).read_text())['tasks']
        except (OSError, ValueError, KeyError) as exc:
            print(f'failure_causes: {path}: not a plan_benchmark JSON ({exc})', file=sys.stderr)
            return 2
        for t in tasks:
            if t['success']:
                continue
            if not t.get('trace'):
                untraced += 1
                continue
            readings.append(read_task(t, lo, hi))
    readings.sort(key=lambda r: (r['config'], r['objects'], r['seed']))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    source = ', '.join(args.runs)
    out.with_suffix('.json').write_text(json.dumps({'runs': args.runs, 'border_margin_m': margin,
                                                    'failed_without_trace': untraced, 'tasks': readings}, indent=1))
    out.with_suffix('.md').write_text(markdown(readings, source, margin))
    print(markdown(readings, source, margin))
    if untraced:
        print(f'failure_causes: {untraced} failed tasks had no trace', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
