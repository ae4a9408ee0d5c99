"""Task budgets: fixed or per box, validated, and which one is spent."""

from __future__ import annotations

import pytest

from nerfdyn_planner.budget import PUSHES, SECONDS, BudgetConfig, TaskBudget


def test_a_per_box_budget_scales_with_the_boxes_and_the_fixed_one_is_its_floor():
    fixed = BudgetConfig(max_pushes=80, max_task_seconds=300.0)
    assert fixed.for_task(4, fixed_plans=8) == TaskBudget(pushes=80, plans=8, seconds=300.0)
    scaled = BudgetConfig(max_pushes=80, pushes_per_box=60, plans_per_box=4, max_task_seconds=100.0,
                          task_seconds_per_box=60.0)
    assert scaled.for_task(1, fixed_plans=8) == TaskBudget(pushes=80, plans=8, seconds=100.0)   # the floor
    assert scaled.for_task(2, fixed_plans=8) == TaskBudget(pushes=120, plans=8, seconds=120.0)
    assert scaled.for_task(4, fixed_plans=8) == TaskBudget(pushes=240, plans=16, seconds=240.0)
    assert scaled.for_task(0, fixed_plans=8).pushes == 80               # a task with no goal still gets one box's
    unlimited = BudgetConfig(pushes_per_box=40, task_seconds_per_box=60.0)   # a fixed 0 (no limit): no floor
    assert unlimited.for_task(1, fixed_plans=8) == TaskBudget(pushes=40, plans=8, seconds=60.0)
    assert BudgetConfig().for_task(6, fixed_plans=20) == TaskBudget(pushes=None, plans=20, seconds=None)


def test_which_budget_is_spent():
    budget = TaskBudget(pushes=3, plans=5, seconds=10.0)
    assert budget.spent(2, 9.9) is None
    assert budget.spent(3, 0.0) == PUSHES
    assert budget.spent(0, 10.0) == SECONDS
    assert TaskBudget(None, 5, None).spent(10**6, 1e9) is None
    assert budget.describe() == '5 plans, 3 pushes, 10 s'


@pytest.mark.parametrize('field', ['max_pushes', 'pushes_per_box', 'plans_per_box', 'max_task_seconds',
                                   'task_seconds_per_box'])
@pytest.mark.parametrize('value', [-1, float('nan'), True])
def test_bad_budgets_are_refused(field, value):
    if 'seconds' not in field and isinstance(value, float):
        value = 1.5                                                       # not an integer
    with pytest.raises(ValueError, match=field):
        BudgetConfig(**{field: value})
