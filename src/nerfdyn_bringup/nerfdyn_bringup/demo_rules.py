"""When the demo ends and how: ground truth against the goal regions, message counting, the end rules.

The planner is read through its typed status (``nerfdyn_common.status``), never its free-text reason."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import yaml

from nerfdyn_common import topics as tp
from nerfdyn_common.status import EndReason, PlannerState
from nerfdyn_planner.tasks import Task

EXIT_SOLVED, EXIT_FAILED, EXIT_STARTUP = 0, 1, 2
GIVE_UP_AFTER_S = 20.0          # the planner reported its replan budget spent this long: it gave up
SIM_CAMERAS = ('cam0', 'cam1', 'cam2', 'cam3')

# Who publishes what (for the per-node message rates of the report).
NODE_TOPICS: dict[str, tuple[str, ...]] = {
    'sim_node': tuple(f'/{c}/image_raw' for c in SIM_CAMERAS) + (tp.OBJECT_POSES_TOPIC,),
    'mask_node': tuple(f'/{c}/object_labels' for c in SIM_CAMERAS),
    'model_node': (tp.LATENTS_TOPIC, tp.CENTERS_TOPIC, tp.RENDER_TOPIC),
    'planner_node': (tp.PLAN_TOPIC, tp.CMD_POSE_TOPIC),
}



def scene_object_names(scene_yaml: str) -> list[str]:
    """The object names of a ``/sim/scene`` message, in ``/sim/object_poses`` order (pusher excluded)."""
    doc = yaml.safe_load(scene_yaml)
    if not isinstance(doc, dict) or not isinstance(doc.get('objects'), list):
        raise ValueError('/sim/scene: expected a mapping with an objects list')
    return [str(o['name']) for o in doc['objects']]


def ground_truth_centers(names: Sequence[str], positions: np.ndarray) -> dict[str, np.ndarray]:
    """name -> (3,) center, from the scene's names and the (N, 3) poses of ``/sim/object_poses``."""
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(names) != len(positions):
        raise ValueError(f'{len(names)} scene objects but {len(positions)} poses')
    return {n: positions[i].copy() for i, n in enumerate(names)}


def goals_inside(task: Task, centers: Mapping[str, np.ndarray]) -> dict[str, bool]:
    """Goal object name -> whether its center is inside its region (missing = outside)."""
    return {n: bool(n in centers and r.contains(np.asarray(centers[n])[:2])) for n, r in task.goals.items()}


class SuccessTracker:
    """How long ``Task.solved`` has held without a break, and when it first held."""

    def __init__(self, task: Task):
        self.task = task
        self.since: float | None = None
        self.first: float | None = None
        self.inside: dict[str, bool] = {}
        self.centers: dict[str, np.ndarray] = {}

    def update(self, t: float, centers: Mapping[str, np.ndarray]) -> bool:
        self.centers = {k: np.asarray(v, dtype=np.float64) for k, v in centers.items()}
        self.inside = goals_inside(self.task, self.centers)
        solved = self.task.solved(self.centers)
        if solved:
            if self.since is None:
                self.since = t
            if self.first is None:
                self.first = t
        else:
            self.since = None
        return solved

    @property
    def solved(self) -> bool:
        return self.since is not None

    def held_for(self, t: float) -> float:
        return 0.0 if self.since is None else max(0.0, t - self.since)

    @property
    def inside_count(self) -> int | None:
        return sum(self.inside.values()) if self.inside else None


# ================================================================================================ counting
@dataclass
class _Count:
    n: int = 0
    first: float = math.nan
    last: float = math.nan


class MessageCounter:
    """Messages per key (a topic, or a diagnostics status name) with first and last arrival times."""

    def __init__(self):
        self.counts: dict[str, _Count] = {}

    def add(self, key: str, t: float) -> None:
        c = self.counts.setdefault(key, _Count())
        if c.n == 0:
            c.first = t
        c.n += 1
        c.last = t

    def count(self, key: str) -> int:
        c = self.counts.get(key)
        return c.n if c else 0

    def rate(self, key: str) -> float:
        """Hz between the first and the last message ((n - 1) / span; 0 below two messages)."""
        c = self.counts.get(key)
        if c is None or c.n < 2 or not c.last > c.first:
            return 0.0
        return (c.n - 1) / (c.last - c.first)

    def summary(self, keys: Iterable[str] = ()) -> dict[str, dict[str, float]]:
        """key -> {count, rate_hz, first_s, last_s}: every key seen, plus ``keys`` (0 when never seen)."""
        out = {}
        for key in sorted({*self.counts, *keys}):
            c = self.counts.get(key, _Count())
            out[key] = {'count': c.n, 'rate_hz': round(self.rate(key), 3),
                        'first_s': None if math.isnan(c.first) else round(c.first, 3),
                        'last_s': None if math.isnan(c.last) else round(c.last, 3)}
        return out


def counted_topics(cameras: Iterable[str] = SIM_CAMERAS) -> list[str]:
    cams = list(dict.fromkeys(cameras))
    return ([f'/{c}/image_raw' for c in cams] + [f'/{c}/object_labels' for c in cams]
            + [tp.LATENTS_TOPIC, tp.CENTERS_TOPIC, tp.RENDER_TOPIC, tp.PLAN_TOPIC, tp.CMD_POSE_TOPIC,
               tp.DIAGNOSTICS_TOPIC, tp.OBJECT_POSES_TOPIC, tp.SCENE_TOPIC])


def rates_by_node(topics: Mapping[str, Mapping[str, float]], diagnostics: Mapping[str, Mapping[str, float]],
                  ) -> dict[str, dict[str, float]]:
    """node -> {topic or 'diagnostics[status]': Hz} for the nodes of the graph."""
    out: dict[str, dict[str, float]] = {}
    for node, names in NODE_TOPICS.items():
        rates = {t: topics[t]['rate_hz'] for t in names if t in topics}
        for status, s in diagnostics.items():
            if status == node or status.startswith(node + ':'):
                rates[f'/diagnostics[{status}]'] = s['rate_hz']
        out[node] = rates
    return out


@dataclass(frozen=True)
class Outcome:
    success: bool
    reason: str
    exit_code: int


def end_decision(*, elapsed: float, timeout: float, startup_timeout: float, hold_s: float, solved_for: float,
                 solved_now: bool, planner_ready: bool, planner_state: str | None, planner_end: str | None,
                 planner_state_for: float, launcher_rc: int | None, interrupted: bool) -> Outcome | None:
    """Whether the demo ends now, and how (None: keep going). The order is the priority.

    ``planner_state`` / ``planner_end``: the planner's ``state`` and ``end_reason`` values (``PlannerState``,
    ``EndReason``), held for ``planner_state_for`` seconds.
    """
    if interrupted:
        return Outcome(False, 'interrupted', EXIT_FAILED)
    if launcher_rc is not None:
        if launcher_rc == 2 or not planner_ready:
            return Outcome(False, f'the graph stopped during start-up (launcher exit code {launcher_rc})', EXIT_STARTUP)
        return Outcome(False, f'the graph stopped (launcher exit code {launcher_rc}): a node died', EXIT_FAILED)
    if solved_now and solved_for >= hold_s:
        return Outcome(True, f'solved: every goal object inside its region for {hold_s:g} s', EXIT_SOLVED)
    if planner_state == PlannerState.DONE and planner_state_for >= hold_s:
        if solved_now:
            return Outcome(True, 'planner done; every goal object inside its region', EXIT_SOLVED)
        return Outcome(False, 'planner done, but the ground truth is not solved', EXIT_FAILED)
    if planner_end in {e.value for e in EndReason if e.gave_up} and planner_state_for >= GIVE_UP_AFTER_S:
        return Outcome(False, f'the planner gave up ({EndReason(planner_end).value.replace("_", " ")})',
                       EXIT_FAILED)
    if not planner_ready and elapsed >= startup_timeout:
        return Outcome(False, f'start-up timeout: planner_node did not report within {startup_timeout:g} s',
                       EXIT_STARTUP)
    if elapsed >= timeout:
        return Outcome(False, f'timeout after {timeout:g} s', EXIT_FAILED)
    return None
