"""The demo's report: report.json and the summary lines."""

from __future__ import annotations

import math
import os
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nerfdyn_bringup.demo_rules import Outcome, rates_by_node
from nerfdyn_common.topics import CMD_POSE_TOPIC as CMD_TOPIC
from nerfdyn_common.topics import (
    LATENTS_TOPIC,
    PLAN_TOPIC,
    RENDER_TOPIC,
)
from nerfdyn_planner.tasks import Task


def typed_value(text: Any) -> Any:
    """'12' -> 12, '0.5' -> 0.5, anything else unchanged."""
    if not isinstance(text, str):
        return text
    try:
        return int(text)
    except ValueError:
        pass
    try:
        v = float(text)
    except ValueError:
        return text
    return v if math.isfinite(v) else text


def planner_summary(values: Mapping[str, str], planning_s: Sequence[float] = ()) -> dict[str, Any]:
    """The planner's last /diagnostics values, the headline ones first (typed)."""
    v = {k: typed_value(x) for k, x in values.items()}
    head = {
        'state': v.get('state'), 'reason': v.get('reason'),
        'commands_sent': v.get('commands_sent'), 'replans': v.get('replans'),
        'plans_published': v.get('plans_published'),
        'last_planning_seconds': v.get('last_planning_s'),
        'expansions_per_second': v.get('expansions_per_second'),
        'planning_seconds_seen': [round(float(s), 3) for s in planning_s],
        'planning_seconds_total_seen': round(float(sum(planning_s)), 3),
    }
    return {**head, 'diagnostics': v}


def machine_info() -> dict[str, Any]:
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {'cores': os.cpu_count(), 'usable_cores': usable, 'load_average': load,
            'platform': platform.platform(), 'python': platform.python_version(), 'hostname': platform.node()}


def _xy(c) -> list[float]:
    return [round(float(c[0]), 4), round(float(c[1]), 4)]


def build_report(*, outcome: Outcome, task: Task | None, task_path: Path, elapsed: float,
                 solved_at: float | None, first_push_at: float | None, planner_ready_at: float | None,
                 pushes: int, planner_values: Mapping[str, str], planning_s: Sequence[float],
                 topics: Mapping[str, Mapping], diagnostics: Mapping[str, Mapping],
                 final_centers: Mapping[str, np.ndarray], initial_centers: Mapping[str, np.ndarray],
                 command: Sequence[str], launch_cmd: Sequence[str], launcher_rc: int | None,
                 options: Mapping[str, Any], files: Mapping[str, str], machine: Mapping[str, Any],
                 ) -> dict[str, Any]:
    """The JSON report (plain types only)."""
    goals = {}
    if task is not None:
        for name, region in task.goals.items():
            c = final_centers.get(name)
            goals[name] = {
                'region': region.to_dict(),
                'final_center': None if c is None else _xy(c),
                'initial_center': None if initial_centers.get(name) is None else _xy(initial_centers[name]),
                'inside': bool(c is not None and region.contains(np.asarray(c)[:2])),
                'distance_to_region_m': None if c is None else round(float(region.distance(np.asarray(c)[:2])), 4),
            }
    return {
        'success': bool(outcome.success),
        'reason': outcome.reason,
        'exit_code': outcome.exit_code,
        'seconds_to_solve': None if solved_at is None or not outcome.success else round(solved_at, 2),
        'seconds_to_solve_from_first_push': None if solved_at is None or first_push_at is None
        or not outcome.success else round(solved_at - first_push_at, 2),
        'wall_seconds': round(elapsed, 2),
        'startup_seconds': None if planner_ready_at is None else round(planner_ready_at, 2),
        'first_push_s': None if first_push_at is None else round(first_push_at, 2),
        'pushes': int(pushes),
        'planner': planner_summary(planner_values, planning_s),
        'task': {'path': str(task_path), 'name': task.name if task else None, 'goals': goals},
        'final_centers': {k: _xy(v) for k, v in final_centers.items()},
        'topics': dict(topics),
        'diagnostics': dict(diagnostics),
        'rates_by_node_hz': rates_by_node(topics, diagnostics),
        'command': list(command),
        'launch_command': list(launch_cmd),
        'launcher_exit_code': launcher_rc,
        'options': dict(options),
        'machine': dict(machine),
        'files': dict(files),
    }


def summary_lines(report: Mapping[str, Any]) -> list[str]:
    p = report['planner']
    lines = [f'demo: {"SOLVED" if report["success"] else "NOT SOLVED"} ({report["reason"]}) after '
             f'{report["wall_seconds"]:.1f} s' + (f', solved at {report["seconds_to_solve"]:.1f} s'
                                                  if report['seconds_to_solve'] is not None else '')]
    if p['state'] is None:
        lines.append(f'demo: {report["pushes"]} pushes; no diagnostics from planner_node')
    else:
        lines.append(f'demo: {report["pushes"]} pushes; planner {p["state"]} ({p["reason"]}), {p["replans"]} plans, '
                     f'last planning {p["last_planning_seconds"]} s at {p["expansions_per_second"]} expansions/s')
    for name, g in report['task']['goals'].items():
        where = g['final_center'] if g['final_center'] is not None else 'not seen'
        lines.append(f'demo: {name}: center {where}, {"inside" if g["inside"] else "outside"} its region'
                     + (f' ({g["distance_to_region_m"] * 100:.1f} cm away)' if g['distance_to_region_m'] else ''))
    topics = report['topics']
    shown = [t for t in ('/cam0/image_raw', '/cam0/object_labels', LATENTS_TOPIC, RENDER_TOPIC, PLAN_TOPIC, CMD_TOPIC)
             if t in topics]
    if shown:
        lines.append('demo: messages (count, Hz): ' + ', '.join(
            f'{t} {topics[t]["count"]} ({topics[t]["rate_hz"]:.2f})' for t in shown))
    return lines
