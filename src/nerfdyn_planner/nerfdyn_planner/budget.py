"""Per-task budgets: how many pushes, plans and seconds a task may take before the planner gives up.

Each budget is fixed or grows with the number of boxes the task places (its goal regions): four boxes
need about four times the pushes of one, and a budget sized for two boxes ends a four-box task half way.
A per-box budget is ``per_box`` × boxes, never below the fixed one, so one setting serves tasks of any
size (a one-box task keeps the fixed budget it was tuned with). ``BudgetConfig`` holds the settings
(planner_node parameters, ``plan_benchmark`` options);
``BudgetConfig.for_task`` resolves them for one task into a ``TaskBudget``. The fixed plan budget is
``MPCConfig.max_replans`` and the paper's criterion (a task fails after its plan failed to execute ten
times) is ``MPCConfig.max_failed_executions``: the controller counts both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# which budget ended a task (CycleResult.budget_spent), for the node's end_reason and the benchmark's records
PUSHES, PLANS, SECONDS, FAILED_EXECUTIONS = 'pushes', 'plans', 'seconds', 'failed_executions'


@dataclass(frozen=True)
class TaskBudget:
    """One task's budgets (None: no limit)."""

    pushes: int | None
    plans: int
    seconds: float | None

    def spent(self, pushes: int, seconds: float) -> str | None:
        """``PUSHES`` or ``SECONDS`` once that budget is used up, else None (plans: the controller's)."""
        if self.pushes is not None and pushes >= self.pushes:
            return PUSHES
        if self.seconds is not None and seconds >= self.seconds:
            return SECONDS
        return None

    def describe(self) -> str:
        parts = [f'{self.plans} plans'] + ([f'{self.pushes} pushes'] if self.pushes is not None else []) + \
            ([f'{self.seconds:g} s'] if self.seconds is not None else [])
        return ', '.join(parts)


@dataclass(frozen=True)
class BudgetConfig:
    """Budget settings; a ``*_per_box`` value > 0 gives per_box × boxes, at least the fixed value
    (0: not used; a fixed 0, no limit, then sets no floor)."""

    max_pushes: int = 0              # pusher commands per task (0: no limit)
    pushes_per_box: int = 0          # > 0: this many pushes per box the task places
    plans_per_box: int = 0           # > 0: this many plans per box (else MPCConfig.max_replans)
    max_task_seconds: float = 0.0    # wall time per task, from its first cycle (0: no limit)
    task_seconds_per_box: float = 0.0

    def __post_init__(self) -> None:
        for name in ('max_pushes', 'pushes_per_box', 'plans_per_box'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f'{name} must be an integer >= 0, got {v!r}')
        for name in ('max_task_seconds', 'task_seconds_per_box'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ValueError(f'{name} must be a finite number >= 0, got {v!r}')

    def for_task(self, boxes: int, fixed_plans: int) -> TaskBudget:
        """The budgets of a task that places ``boxes`` boxes (at least 1 counts); ``fixed_plans``: the fixed
        plan budget (``MPCConfig.max_replans``)."""
        n = max(int(boxes), 1)
        pushes = max(self.pushes_per_box * n, self.max_pushes) if self.pushes_per_box else (self.max_pushes or None)
        plans = max(self.plans_per_box * n, int(fixed_plans)) if self.plans_per_box else int(fixed_plans)
        seconds = max(self.task_seconds_per_box * n, self.max_task_seconds) if self.task_seconds_per_box \
            else (self.max_task_seconds or None)
        return TaskBudget(pushes, plans, None if seconds is None else float(seconds))
