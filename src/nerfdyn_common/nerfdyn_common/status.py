"""What the nodes report on ``/diagnostics``: levels, the planner's states and end reasons, and its fixed keys.

The single place that documents the typed status (pure module, no ROS imports). Each node publishes one
``diagnostic_msgs/DiagnosticStatus`` named after itself (mask_node adds one per camera) whose ``values``
are ``KeyValue`` pairs. ``planner_node``'s keys are :class:`PlannerKey`; its ``state`` value is a
:class:`PlannerState`, ``end_reason`` an :class:`EndReason`, the counters decimal integers, the ``*_s``
values seconds. Readers (the demo, the tests) compare these, never the free-text ``reason``/``message``.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass, field
from enum import StrEnum

# diagnostic_msgs/DiagnosticStatus levels (copied so that pure modules need no ROS import)
OK, WARN, ERROR = 0, 1, 2

PLANNER_STATUS = 'planner_node'        # the DiagnosticStatus.name of planner_node's status
MODEL_STATUS = 'model_node'
MASK_STATUS = 'mask_node'
SIM_STATUS = 'sim_node: pusher commands'


class PlannerState(StrEnum):
    """``state``: what planner_node is doing (the ``reason`` value says why, in words)."""

    PLANNING = 'planning'      # a cycle (encode, MPC, LS-RRT when it must replan) is running
    EXECUTING = 'executing'    # commands of a plan are being sent
    DONE = 'done'              # the model sees every goal object in its region; no more commands
    PAUSED = 'paused'          # disabled (~/enable false) or no complete observation for a while
    WAITING = 'waiting'        # for an observation, a pusher pose, or after a cycle sent nothing


class EndReason(StrEnum):
    """``end_reason``: why the planner stopped trying, or ``none`` while it still tries."""

    NONE = 'none'
    SOLVED = 'solved'                              # state done
    REPLAN_BUDGET_SPENT = 'replan_budget_spent'    # max_replans (or plans_per_box × boxes if more) plans made
    PUSH_BUDGET_SPENT = 'push_budget_spent'        # max_pushes (or pushes_per_box × boxes if more) commands sent
    TIME_BUDGET_SPENT = 'time_budget_spent'        # max_task_seconds (or task_seconds_per_box × boxes if more) gone
    EXECUTION_FAILED = 'execution_failed'          # the plan failed to execute max_failed_executions times
    # every end but SOLVED and NONE: the planner gave up; no more commands until ~/enable (a new attempt)

    @property
    def gave_up(self) -> bool:
        return self not in (EndReason.NONE, EndReason.SOLVED)


class PlannerKey(StrEnum):
    """The fixed keys of planner_node's ``KeyValue``s (more keys may follow them: rejected_inputs_<reason>, ...)."""

    STATE = 'state'
    REASON = 'reason'                      # free text, for people
    END_REASON = 'end_reason'
    ENABLED = 'enabled'                    # 'true' / 'false'
    COMMANDS_SENT = 'commands_sent'
    REJECTED = 'rejected'                  # by the safety envelope; per reason: rejected_<reason>
    HELD_FOR_SPEED = 'held_for_speed'      # commands the envelope delayed to keep the speed limits
    REPLANS = 'replans'
    PLANS_PUBLISHED = 'plans_published'
    LAST_PLANNING_S = 'last_planning_s'
    EXPANSIONS_PER_SECOND = 'expansions_per_second'
    CYCLES = 'cycles'
    LAST_CYCLE_S = 'last_cycle_s'
    OBSERVATIONS = 'observations'
    DROPPED_OBSERVATIONS = 'dropped_observations'
    DROPPED_UNSETTLED = 'dropped_unsettled'
    DROPPED_STALE = 'dropped_stale'
    SKIPPED_NO_PUSHER_POSE = 'skipped_no_pusher_pose'
    PUSHER_RESYNCS = 'pusher_resyncs'
    INPUT_PAUSES = 'input_pauses'
    TIME_JUMPS = 'time_jumps'
    NO_PLAN = 'no_plan'
    ENCODE_FAILED = 'encode_failed'
    FAILED_CYCLES = 'failed_cycles'
    DISCARDED_CYCLES = 'discarded_cycles'
    LAST_COMMAND = 'last_command'          # 'x,y,z' (m) or ''


@dataclass
class RateLimiter:
    """At most one event per key every ``period_s``; counts what it suppressed in between."""

    period_s: float
    _last: dict[Hashable, float] = field(default_factory=dict)
    _suppressed: dict[Hashable, int] = field(default_factory=dict)

    def allow(self, key: Hashable, now_s: float) -> tuple[bool, int]:
        """(emit?, events suppressed for this key since the last emitted one)."""
        last = self._last.get(key)
        if last is not None and now_s - last < self.period_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False, 0
        self._last[key] = now_s
        return True, self._suppressed.pop(key, 0)
