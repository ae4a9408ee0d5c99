"""One planning cycle, the same for planner_node and plan_benchmark: observation → command or nothing.

``PlanningSession.cycle`` encodes the observation with the model, runs one MPC cycle (LS-RRT when it
must replan) and turns the chosen action into a pusher pose command through the safety envelope: the
command is a step from the envelope's reference (the last accepted command, or the measured pusher
position before the first), inside the workspace, at push height, from a fresh observation. If the
envelope rejects it, nothing is sent and the reason is counted. The task's budgets (``budget``: pushes,
plans and seconds, fixed or per box) end it: a cycle after one is spent sends nothing and says which in
``CycleResult.budget_spent``.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from nerfdyn_planner.budget import BudgetConfig
from nerfdyn_planner.mpc import Decision, MPCConfig, MPCController
from nerfdyn_planner.rrt import RRTConfig
from nerfdyn_planner.safety import STALE_OBSERVATION, EnvelopeConfig, SafetyEnvelope
from nerfdyn_planner.tasks import GoalRegion, Task, check_box_order


@dataclass
class CycleResult:
    """What one cycle decided.

    Attributes:
        command: (3,) pusher position to publish (world frame), or None.
        status: 'done', 'executing', 'replanned', 'no_plan', 'rejected', 'encode_failed'.
        reason: why nothing is sent (envelope reason, encode error, planner message).
        decision: the MPC decision (None if encoding failed); encode_seconds, cycle_seconds.
        centers: name → (3,) center of mass the cycle planned from (the pusher's placed, see below).
    """

    command: np.ndarray | None
    status: str
    reason: str | None = None
    decision: Decision | None = None
    encode_seconds: float = 0.0
    cycle_seconds: float = 0.0
    centers: dict = field(default_factory=dict)
    pusher_error: float | None = None     # m: the encoded pusher's xy distance from where the robot has it
    budget_spent: str | None = None       # the budget that ended the task (nerfdyn_planner.budget), if one did


def shrink_goals(task: Task, margin: float) -> Task:
    """The task with every goal region shrunk by ``margin`` meters on each side (never below 1 cm wide)."""
    goals = {}
    for name, g in task.goals.items():
        mx = min(margin, (g.xmax - g.xmin - 0.01) / 2)
        my = min(margin, (g.ymax - g.ymin - 0.01) / 2)
        goals[name] = GoalRegion(name, g.xmin + max(mx, 0), g.ymin + max(my, 0), g.xmax - max(mx, 0),
                                 g.ymax - max(my, 0))
    return Task(goals, None, task.workspace, task.name)


GOAL_MARGIN = 0.02        # m: goal regions are planned for shrunk by this (see PlanningSession)
HOLD_MARGIN = 0.005       # m: an object this far inside its region counts as placed (see PlanningSession)


def check_margins(goal_margin: float, hold_margin: float) -> None:
    """ValueError unless 0 <= hold_margin <= goal_margin (m): a held object's region is never the smaller."""
    if not 0.0 <= hold_margin <= goal_margin:
        raise ValueError(f'hold_margin must be in [0, goal_margin = {goal_margin}] m, got {hold_margin}')


class PlanningSession:
    """Model + task + MPC + safety envelope; no ROS, no simulator."""

    def __init__(self, model, task: Task, label_names: Sequence[str], rrt: RRTConfig | None = None,
                 mpc: MPCConfig | None = None, envelope: EnvelopeConfig | None = None, goal_margin: float = GOAL_MARGIN,
                 clock=None, place_pusher: bool = True, clean_pusher_tolerance: float = 0.004,
                 hold_margin: float = HOLD_MARGIN, budget: BudgetConfig | None = None,
                 box_order: str = 'together'):
        self.model = model
        self.task = task
        # the robot knows where its pusher is (the envelope's reference: the last command it reached, or
        # the measured pose): the pusher node is put there (T(q)[z_a]) instead of where the images, with
        # boxes occluding it, put it; its latent comes from the last view whose encoding agreed with the
        # robot to within clean_pusher_tolerance (an unoccluded one). The newest clean view is taken: a
        # template from far away predicted pushes worse with the MLP models (its volume warped by a large
        # offset; 20 pushes: 2.9 cm mean error against 2.0 cm; with the shipped object-centred Φ 1.9 against
        # 2.1 cm), though keeping one would let its memo serve replans
        self.place_pusher = place_pusher and hasattr(model, 'place_pusher')
        self.clean_pusher_tolerance = clean_pusher_tolerance
        self._pusher_template = None
        # the time an observation's age is measured against when a command is admitted (planning time
        # counts); plan_benchmark passes the simulator's clock, which stands still while it computes
        self.clock = clock
        # plan for regions shrunk by goal_margin: the model's centers are ~1 cm off, and a pushed box
        # slides on a little, so a center just inside the region in the model can be outside on the table.
        # An object the model already has hold_margin inside its region counts as placed (its region is
        # shrunk by hold_margin only) while it stays there and another object is still out: the planner
        # does not leave a box half-way to push one that is in already a little deeper; that comes last
        check_margins(goal_margin, hold_margin)
        self.planning_task = shrink_goals(task, goal_margin)
        self._held_goals = shrink_goals(task, hold_margin).goals if hold_margin < goal_margin else None
        # box_order='nearest_first': each plan is for one box (the focus: of those not placed, the one the
        # model has nearest its region, kept until it is placed) plus the boxes already inside their held
        # regions, which must stay there; the others are free. A tree for one box is a 1-box search, where
        # one for all of them grows with the product of their pushes
        check_box_order(box_order)
        self.box_order = box_order
        self.focus: str | None = None
        self.label_names = tuple(label_names)
        mpc = mpc or MPCConfig()
        self.budget = (budget or BudgetConfig()).for_task(len(task.goals), mpc.max_replans)
        self.controller = MPCController(model, self.planning_task, label_names, rrt,
                                        replace(mpc, max_replans=self.budget.plans))
        self.envelope = SafetyEnvelope(envelope)
        self.statuses: Counter[str] = Counter()
        self.cycles = 0
        self.pushes = 0                           # commands returned in this attempt at the task
        self._started: float | None = None        # monotonic time of this attempt's first cycle

    def set_pusher_position(self, position) -> bool:
        """The measured pusher position (x, y, z) m (robot proprioception); anchors the first command."""
        return self.envelope.set_reference(position)

    def reset(self, new_attempt: bool = True) -> None:
        """Start over: the next cycle plans from its observation. ``new_attempt`` (a new task, or the
        operator's restart) also refills every budget; a re-anchoring within the same attempt does not."""
        self.controller.reset(budget=new_attempt)
        self.envelope.reset()
        self._pusher_template = None
        self.focus = None
        if new_attempt:
            self.pushes, self._started = 0, None

    @property
    def task_seconds(self) -> float:
        """Wall time since this attempt's first cycle (s)."""
        return 0.0 if self._started is None else time.monotonic() - self._started

    def cycle(self, observation, now_s: float | None = None, observation_stamp_s: float | None = None) -> CycleResult:
        """One cycle on a perception ``MultiViewObservation``."""
        t0 = time.monotonic()
        now_s = time.time() if now_s is None else now_s
        stamp = observation.stamp_ns * 1e-9 if observation_stamp_s is None else observation_stamp_s
        self.cycles += 1
        if self._started is None:
            self._started = t0
        spent = self.budget.spent(self.pushes, self.task_seconds)
        if spent is not None:
            return self._done(CycleResult(None, 'no_plan', f'{spent} budget spent ({self.budget.describe()})',
                                          budget_spent=spent), t0)
        try:
            state = self.model.encode_observation(observation)
        except (ValueError, RuntimeError) as exc:
            return self._done(CycleResult(None, 'encode_failed', str(exc)), t0)
        ref = self.envelope.reference
        pusher_error = None
        if state.pusher >= 0 and ref is not None and self.place_pusher:
            state, pusher_error = self._placed(state, ref)
        t_enc = time.monotonic() - t0
        centers = {self.label_names[int(k) - 1]: state.com[i].cpu().numpy()
                   for i, k in enumerate(state.labels.tolist())}
        if state.pusher < 0:
            return self._done(CycleResult(None, 'encode_failed', 'the pusher is not visible', None, t_enc,
                                          centers=centers), t0)
        self.controller.task = self._task_for(centers)
        decision = self.controller.step(state)
        if decision.action is None:
            return self._done(CycleResult(None, decision.status, decision.info.get('reason'), decision, t_enc,
                                          centers=centers, pusher_error=pusher_error,
                                          budget_spent=decision.info.get('budget_spent')), t0)
        if ref is None:
            return self._done(CycleResult(None, 'rejected', 'no_reference', decision, t_enc, centers=centers), t0)
        command = self.envelope.clamp_step(ref[:2] + decision.action)
        # the observation's age counts up to now, planning time included: a long plan is executed from
        # the next (fresh) observation instead
        admit_time = self.clock() if self.clock is not None else now_s + (time.monotonic() - t0)
        reason = self.envelope.admit(command, admit_time, stamp)
        if reason == STALE_OBSERVATION:
            self.controller.undo_step()
            return self._done(CycleResult(None, 'rejected', reason, decision, t_enc, centers=centers), t0)
        if reason is not None:
            self.controller.reset()            # the plan assumed this step: plan again next cycle
            return self._done(CycleResult(None, 'rejected', reason, decision, t_enc, centers=centers), t0)
        self.pushes += 1
        return self._done(CycleResult(command, decision.status, None, decision, t_enc, centers=centers,
                                      pusher_error=pusher_error), t0)

    def _task_for(self, centers: dict) -> Task:
        """The task planned for, given the objects' centers (name → (3,)): each goal region shrunk by
        goal_margin, or by hold_margin for an object already that far inside while some other object is
        not (once all are, the last pushes take every one goal_margin in, as without holding). With
        box_order='nearest_first' only the focus and the held objects are goals (see ``_focus_task``)."""
        if self.box_order == 'nearest_first':
            return self._focus_task(centers)
        if self._held_goals is None:
            return self.planning_task
        held = self._held(centers)
        if not held or len(held) == len(self._held_goals):
            return self.planning_task
        goals = {name: self._held_goals[name] if name in held else region
                 for name, region in self.planning_task.goals.items()}
        return Task(goals, None, self.task.workspace, self.task.name)

    @property
    def _hold_regions(self) -> dict[str, GoalRegion]:
        """Each goal's held region (its planning region when hold_margin = goal_margin: no holding)."""
        return self._held_goals or self.planning_task.goals

    def _held(self, centers: dict) -> set[str]:
        """The goal objects the model has inside their held regions."""
        return {name for name, region in self._hold_regions.items()
                if name in centers and region.contains(centers[name][:2])}

    def _focus_task(self, centers: dict) -> Task:
        """The focus object in its planning region and every other held object in its held region.

        The focus is kept until the model has it inside its planning region (or loses sight of it); then
        the unplaced object nearest its region becomes the focus and the controller plans afresh (the
        rest of the old plan was for the old focus). Once every object is placed the whole planning task
        is returned, so the controller's 'done' means the task's done."""
        goals = self.planning_task.goals
        out = {name: region.distance(centers[name][:2]) for name, region in goals.items()
               if name in centers and not region.contains(centers[name][:2])}
        if not out:
            self.focus = None
            return self.planning_task
        if self.focus not in out:
            if self.focus is not None:
                self.controller.reset()           # a new focus: the old plan's rest moves the old one
            self.focus = min(out, key=out.get)
        held = self._held(centers) - {self.focus}
        focused = {name: goals[name] if name == self.focus else self._hold_regions[name]
                   for name in goals if name == self.focus or name in held}
        return Task(focused, None, self.task.workspace, self.task.name)

    def _placed(self, state, ref: np.ndarray):
        """(state with the pusher at ref's xy, the encoded pusher's xy error in m)."""
        error = float(np.linalg.norm(state.com[state.pusher, :2].cpu().numpy() - ref[:2]))
        if self._pusher_template is None or error <= self.clean_pusher_tolerance:
            self._pusher_template = state.pusher_model
        return self.model.place_pusher(state, ref[:2], self._pusher_template), error

    def _done(self, result: CycleResult, t0: float) -> CycleResult:
        result.cycle_seconds = time.monotonic() - t0
        self.statuses[result.status] += 1
        return result

    def summary(self) -> dict:
        c = self.controller
        return {'cycles': self.cycles, 'statuses': dict(self.statuses), 'replans': c.replans,
                'failed_executions': c.failed_executions, 'pushes': self.pushes, 'box_order': self.box_order,
                'budget': {'pushes': self.budget.pushes, 'plans': self.budget.plans, 'seconds': self.budget.seconds},
                'planning_seconds': c.planning_seconds, 'envelope': self.envelope.summary(), 'plans': c.plans}
