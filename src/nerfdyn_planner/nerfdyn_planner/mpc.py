"""Model-based control around LS-RRT (paper Appendix D, "Model-based Control").

Each cycle gets the state encoded from the current observation. If the task is done (by the model's
own centers) it stops; if there is no plan, the plan is used up, or the observed centers have drifted
more than ``replan_threshold`` from where the plan expected them, LS-RRT plans again from this state. With
``border_replan`` it also plans again as soon as an object has come that much further into the border band
(``object_margin`` from the workspace edge) than the plan expected: a box sliding toward the edge is caught while
there is room behind it, before the deviation grows to ``replan_threshold``.
Otherwise it samples short action sequences around the plan's next actions, predicts them with the
model (one batched call per horizon step) and returns the first action of the sequence whose
predicted centers best follow the plan's next center targets.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from nerfdyn_planner.budget import FAILED_EXECUTIONS, PLANS
from nerfdyn_planner.rrt import GoalCost, LatentRRT, PlanResult, RRTConfig, border_violations
from nerfdyn_planner.tasks import Task

# the reason of a plan whose tree never got better than its root: nothing to execute (the next cycle plans again)
NO_ACTION_FOUND = 'no action found'


@dataclass(frozen=True)
class MPCConfig:
    horizon: int = 3                 # steps of each sampled sequence
    candidates: int = 16             # sampled sequences per cycle (the plan's own is one of them)
    action_noise: float = 0.5        # rad: direction noise of the sampled sequences around the plan's
    replan_threshold: float = 0.025  # m: max center deviation (any object) before replanning
    border_replan: float = 0.0       # m: replan when an object's center is this much further into the border band
                                     # than the plan expected (any object, bystanders too: one pushed off the
                                     # table ends the task); 0 = off
    max_replans: int = 20
    max_failed_executions: int = 0   # the paper's criterion: give up once a plan failed to execute this many
                                     # times (a replan while a plan was being followed); 0 = no limit
    pusher_weight: float = 0.5       # weight of the pusher in the tracking cost
    reuse_plan: bool = True          # a replan first tries the rest of the old plan from the new state
                                     # (kept if the model says it still solves; else a branch to grow on)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.replan_threshold) and self.replan_threshold > 0):
            raise ValueError(f'replan_threshold must be a finite distance > 0 m, got {self.replan_threshold}')
        if not (math.isfinite(self.border_replan) and self.border_replan >= 0):
            raise ValueError(f'border_replan must be a finite distance >= 0 m, got {self.border_replan}')
        if self.max_replans < 1:
            raise ValueError(f'max_replans must be >= 1, got {self.max_replans}')
        if self.max_failed_executions < 0:
            raise ValueError(f'max_failed_executions must be >= 0, got {self.max_failed_executions}')


@dataclass
class Decision:
    """One control cycle's outcome.

    Attributes:
        action: (2,) pusher translation to execute, or None (done / no plan).
        status: 'done', 'executing', 'replanned', 'no_plan'.
        plan: the current plan; plan_index: how many of its steps were executed.
        planning_seconds: time spent in LS-RRT during this cycle.
        deviation: max center deviation from the plan (m) that was measured.
    """

    action: np.ndarray | None
    status: str
    plan: PlanResult | None
    plan_index: int
    planning_seconds: float = 0.0
    deviation: float = 0.0
    info: dict = field(default_factory=dict)


class MPCController:
    """Plan with LS-RRT, follow the plan with short-horizon sampling, replan on mismatch."""

    def __init__(self, model, task: Task, label_names: Sequence[str], rrt: RRTConfig | None = None,
                 cfg: MPCConfig | None = None):
        self.model = model
        self.task = task
        self.label_names = tuple(label_names)
        self.rrt_cfg = rrt or RRTConfig()
        self.cfg = cfg or MPCConfig()
        self.rng = np.random.default_rng(self.rrt_cfg.seed + 1)
        self.plan: PlanResult | None = None
        self.index = 0
        self.replans = 0
        self.failed_executions = 0      # replans of a plan that was being followed (deviation or used up)
        self.planning_seconds = 0.0
        self.plans: list[dict] = []

    def reset(self, budget: bool = False) -> None:
        """Forget the plan: the next cycle plans from its observation. ``budget`` also refills the
        replan budget (a new attempt at the task, e.g. after a pause), not just a new plan."""
        self.plan, self.index = None, 0
        if budget:
            self.replans = self.failed_executions = 0

    def undo_step(self) -> None:
        """The last returned action was not executed (e.g. its observation went stale while planning)."""
        self.index = max(0, self.index - 1)

    def _replan(self, state) -> float:
        cfg = replace(self.rrt_cfg, seed=self.rrt_cfg.seed + 1000 * self.replans)
        rest = None
        if self.cfg.reuse_plan and self.plan is not None and self.index < len(self.plan.actions):
            rest = self.plan.actions[self.index:]
        t0 = time.monotonic()
        self.plan = LatentRRT(self.model, self.task, self.label_names, cfg).plan(state, seed_actions=rest)
        self.index = 0
        self.replans += 1
        dt = time.monotonic() - t0
        self.planning_seconds += dt
        self.plans.append(self.plan.summary())
        return dt

    def deviation(self, state) -> float:
        """Max distance (m) between the goal objects' centers and the plan's expected centers at this step.

        The pusher is left out: where it goes is the controller's own choice (the tracking sequences
        bend the plan's actions), and a pusher off the plan's path is steered back, not replanned for.
        So is an object the task has no goal for (with box_order='nearest_first', the boxes not yet
        worked on): the plan does not care where it goes, and a nudged bystander is no reason to replan."""
        if self.plan is None or self.index >= len(self.plan.com_path):
            return float('inf')
        expected = self.plan.com_path[self.index]
        error = np.linalg.norm(state.com[:, :2].cpu().numpy() - expected, axis=1)
        labels = tuple(int(k) for k in state.labels.tolist())
        watched = [i for i in GoalCost(self.task, labels, self.label_names).index.values() if i != state.pusher]
        return float(error[watched].max()) if watched else 0.0

    def border_entry(self, state) -> float:
        """How much further (m) the observed centers have come into the border band than the plan expected at
        this step (the largest over the objects, 0 for none; the band is ``object_margin`` wide). With no plan
        to follow: 0."""
        if self.plan is None or self.index >= len(self.plan.com_path):
            return 0.0
        observed = state.com[None, :, :2].cpu().numpy()
        expected = self.plan.com_path[self.index][None]
        deeper = border_violations(self.rrt_cfg, observed, state.pusher) - border_violations(self.rrt_cfg, expected,
                                                                                              state.pusher)
        return float(max(deeper.max(), 0.0))

    def step(self, state) -> Decision:
        """One control cycle from the state encoded from the latest observation."""
        labels = tuple(int(k) for k in state.labels.tolist())
        cost, _ = GoalCost(self.task, labels, self.label_names)(state.com[None, :, :2].cpu().numpy())
        if cost[0] == 0:
            return Decision(None, 'done', self.plan, self.index)
        planning, status = 0.0, 'executing'
        if self.plan is not None and tuple(self.plan.labels) != labels:
            self.plan = None                          # the set of seen objects changed
        dev = self.deviation(state)
        toward_border = self.cfg.border_replan > 0 and self.border_entry(state) > self.cfg.border_replan
        if (self.plan is None or self.index >= len(self.plan.actions) or dev > self.cfg.replan_threshold
                or toward_border):
            if self.plan is not None and len(self.plan.actions):
                self.failed_executions += 1       # the plan being followed did not get the task done
            spent = self._budget_spent()
            if spent is not None:
                followed, self.plan = self.plan, None
                return Decision(None, 'no_plan', followed, self.index, 0.0, dev,
                                {'reason': spent[1], 'budget_spent': spent[0]})
            planning = self._replan(state)
            status = 'replanned'
            if len(self.plan.actions) == 0:
                return Decision(None, 'no_plan', self.plan, 0, planning, dev, {'reason': NO_ACTION_FOUND})
        action = self._track(state)
        self.index += 1
        return Decision(action, status, self.plan, self.index, planning, dev)

    def _budget_spent(self) -> tuple[str, str] | None:
        """(which budget, why in words) once no more plans may be made, else None."""
        if self.replans >= self.cfg.max_replans:
            return PLANS, f'replan budget spent ({self.replans} plans)'
        limit = self.cfg.max_failed_executions
        if limit and self.failed_executions >= limit:
            return FAILED_EXECUTIONS, f'the plan failed to execute {self.failed_executions} times'
        return None

    def _track(self, state) -> np.ndarray:
        """The first action of the sampled sequence that best follows the plan's next centers."""
        cfg, plan, i = self.cfg, self.plan, self.index
        H = min(cfg.horizon, len(plan.actions) - i)
        planned = plan.actions[i:i + H]                                       # (H, 2)
        K = cfg.candidates
        seqs = np.repeat(planned[None], K, axis=0)
        if K > 1:
            angle = self.rng.normal(0.0, cfg.action_noise, size=(K - 1, H))
            c, s = np.cos(angle), np.sin(angle)
            x, y = planned[None, :, 0], planned[None, :, 1]
            seqs[1:, :, 0] = c * x - s * y
            seqs[1:, :, 1] = s * x + c * y
        targets = plan.com_path[i + 1:i + 1 + H]                              # (H, m, 2)
        weights = np.ones(targets.shape[1])
        weights[state.pusher] = cfg.pusher_weight
        states = [state] * K
        score = np.zeros(K)
        for h in range(H):
            states = self.model.step_batch(states, torch.as_tensor(seqs[:, h], dtype=torch.float32))
            com = np.stack([s.com[:, :2].cpu().numpy() for s in states])
            score += (np.linalg.norm(com - targets[h], axis=-1) * weights).sum(-1)
        return seqs[int(score.argmin()), 0].copy()
