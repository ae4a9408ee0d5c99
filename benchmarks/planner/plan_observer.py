"""Observe every LS-RRT search of a closed-loop run from a benchmark script, leaving the planner untouched.

    with around_each_plan(lambda search, rrt, root: search()):
        plan_benchmark.run_task(...)

``wrapper(search, rrt, root)`` is called in place of each ``LatentRRT.plan``: ``search()`` runs the real
search and returns its ``PlanResult``, which the wrapper returns (timing, profiling or probing around it).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from nerfdyn_planner.rrt import LatentRRT, PlanResult

Wrapper = Callable[[Callable[[], PlanResult], LatentRRT, object], PlanResult]


@contextmanager
def around_each_plan(wrapper: Wrapper) -> Iterator[None]:
    plan = LatentRRT.plan

    def observed(self: LatentRRT, root, *args, **kwargs) -> PlanResult:
        return wrapper(lambda: plan(self, root, *args, **kwargs), self, root)

    LatentRRT.plan = observed
    try:
        yield
    finally:
        LatentRRT.plan = plan
