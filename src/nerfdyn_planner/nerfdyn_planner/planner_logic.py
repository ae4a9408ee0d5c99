"""planner_node's logic without ROS: when to run a planning cycle, on which observation, and what the
node reports.

``PlannerLoop`` sits between the node's callbacks (observations, measured pusher poses, the enable
service, a periodic input check) and one ``PlanningSession``. A worker thread runs::

    while running:
        job = loop.next_job(timeout=0.1)           # the newest usable observation, or None
        if job is not None:
            result = session.cycle(job.observation, job.now_s, job.stamp_s)
            loop.finish(job, result, publish_command, publish_plan)

Rules (docs/design.md and planner_node's docstring):
- only the newest observation is kept; it is used only if its stamp is later than the last command's
  time + ``command_settle_s`` (older ones still show the pusher moving) and it is not older than
  ``max_observation_age_s``; everything else is dropped and counted;
- after a reset (start, enable, cameras back, pusher off its command) the session's safety envelope is
  anchored on the measured pusher pose before the first command; without one there is no cycle;
- once a command was sent, a settled measured pose farther than ``pusher_tolerance`` from it means the
  cell did not execute it (rejected, blocked): the session is reset and re-anchored on the measurement;
- disabling, or no complete observation for ``observation_timeout_s`` (the reason names the silent
  camera), pauses: the cycle in flight is aborted or its result discarded (an epoch counter), and no
  command is published until it resumes with a fresh plan;
- done (the model puts every goal object in its region) stops the cycles until enabled again;
- time going back (``time_jumped``: a looped bag, a reset clock) forgets everything kept by stamp (the last
  command's time, the measured pose), discards the cycle in flight and plans afresh.

States (``nerfdyn_common.status.PlannerState``): ``planning``, ``executing``, ``done``, ``paused``, ``waiting``,
with a reason in words and an ``EndReason`` (``solved``, ``none``, or the budget that made it give up:
``replan_budget_spent``, ``push_budget_spent``, ``time_budget_spent``, ``execution_failed``); ``report`` gives
them and the counters under the fixed keys of ``nerfdyn_common.status.PlannerKey``.
Pure module: threading, numpy and the planner's own modules; no rclpy.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from nerfdyn_common.status import OK, WARN, EndReason, PlannerState
from nerfdyn_common.status import PlannerKey as K
from nerfdyn_planner import budget as B
from nerfdyn_planner.budget import BudgetConfig
from nerfdyn_planner.mpc import MPCConfig
from nerfdyn_planner.rrt import RRTConfig
from nerfdyn_planner.safety import ENVELOPE_REASONS, EnvelopeConfig

PLANNING, EXECUTING, DONE, PAUSED, WAITING = (PlannerState.PLANNING, PlannerState.EXECUTING, PlannerState.DONE,
                                              PlannerState.PAUSED, PlannerState.WAITING)
STATES = tuple(PlannerState)
DISABLED = 'disabled'
NO_PUSHER_POSE = 'no pusher pose'
BUDGET_END_REASONS = {B.PLANS: EndReason.REPLAN_BUDGET_SPENT, B.PUSHES: EndReason.PUSH_BUDGET_SPENT,
                      B.SECONDS: EndReason.TIME_BUDGET_SPENT, B.FAILED_EXECUTIONS: EndReason.EXECUTION_FAILED}


class CycleAborted(Exception):
    """Raised inside a cycle by ``InterruptibleModel`` once the loop paused or stopped.

    Not a ``RuntimeError``: ``PlanningSession.cycle`` turns those into 'encode_failed'.
    """


class InterruptibleModel:
    """A world model whose ``encode_observation`` and ``step_batch`` raise ``CycleAborted`` after ``abort()``.

    LS-RRT calls ``step_batch`` once per batch of expansions, so a search of many seconds stops within one
    batch when the node pauses or shuts down. Every other attribute is the wrapped model's.
    """

    def __init__(self, model) -> None:
        self.model = model
        self._abort = threading.Event()

    def __getattr__(self, name: str):
        return getattr(self.model, name)

    def abort(self) -> None:
        self._abort.set()

    def clear(self) -> None:
        self._abort.clear()

    @property
    def aborted(self) -> bool:
        return self._abort.is_set()

    def _check(self) -> None:
        if self._abort.is_set():
            raise CycleAborted('the planning cycle was aborted (paused or shutting down)')

    def encode_observation(self, *args, **kwargs):
        self._check()
        return self.model.encode_observation(*args, **kwargs)

    def step_batch(self, *args, **kwargs):
        self._check()
        return self.model.step_batch(*args, **kwargs)


# ---------------------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class LoopConfig:
    """Timing of the loop (seconds, meters); see the module docstring."""

    command_settle_s: float = 0.4
    observation_timeout_s: float = 2.0
    max_observation_age_s: float = 5.0
    pusher_tolerance: float = 0.005

    def __post_init__(self) -> None:
        for name in ('command_settle_s', 'observation_timeout_s', 'max_observation_age_s', 'pusher_tolerance'):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f'{name} must be a finite number >= 0, got {v!r}')
        if self.observation_timeout_s <= 0:
            raise ValueError(f'observation_timeout_s must be > 0, got {self.observation_timeout_s}')


@dataclass(frozen=True)
class PlannerSettings:
    """Everything ``settings_from_parameters`` derives from the node's parameters."""

    rrt: RRTConfig
    mpc: MPCConfig
    envelope: EnvelopeConfig
    loop: LoopConfig
    budget: BudgetConfig = field(default_factory=BudgetConfig)


def _pair(values: Mapping, name: str) -> tuple[float, float]:
    v = list(values[name])
    if len(v) != 2 or not all(math.isfinite(float(x)) for x in v):
        raise ValueError(f'parameter {name}: expected [x, y] (two finite numbers, meters), got {v}')
    return float(v[0]), float(v[1])


def settings_from_parameters(values: Mapping) -> PlannerSettings:
    """Build and cross-check the configs from planner_node's parameter values.

    Keys: max_samples, max_seconds, rrt_batch, seed, steer, contact_tolerance, push_rollouts, push_rollout_steps,
    shortcut, replan_threshold, max_replans, reuse_plan, workspace_min, workspace_max, workspace_margin, push_height,
    max_step, max_observation_age_s, command_settle_s, observation_timeout_s, pusher_tolerance (and optionally
    border_slack, border_drift, stuck_pushed_only, moving_margin, push_detour, chain_guard, placed_guard,
    border_replan, max_speed, max_command_rate_hz, max_failed_executions and the task budgets max_pushes,
    pushes_per_box, plans_per_box, max_task_seconds, task_seconds_per_box: 0 or absent = not used). Raises
    ``ValueError`` naming the parameter at fault. The RRT's action step is ``max_step``, so planned steps are
    exactly what the envelope lets through.
    """
    lo, hi = _pair(values, 'workspace_min'), _pair(values, 'workspace_max')
    try:
        envelope = EnvelopeConfig(workspace_min=lo, workspace_max=hi, margin=float(values['workspace_margin']),
                                  push_height=float(values['push_height']), max_step=float(values['max_step']),
                                  max_observation_age_s=float(values['max_observation_age_s']),
                                  max_speed=float(values.get('max_speed', EnvelopeConfig.max_speed)),
                                  max_rate_hz=float(values.get('max_command_rate_hz', EnvelopeConfig.max_rate_hz)))
    except ValueError as exc:
        raise ValueError(f'safety envelope parameters (workspace_min, workspace_max, workspace_margin, push_height, '
                         f'max_step, max_observation_age_s, max_speed, max_command_rate_hz): {exc}') from None
    try:
        rrt = RRTConfig(max_samples=int(values['max_samples']), max_seconds=float(values['max_seconds']),
                        batch=int(values['rrt_batch']), step=float(values['max_step']), workspace_min=lo,
                        workspace_max=hi, seed=int(values['seed']), steer=float(values['steer']),
                        contact_tolerance=float(values['contact_tolerance']),
                        push_rollouts=int(values['push_rollouts']),
                        push_rollout_steps=int(values['push_rollout_steps']), shortcut=bool(values['shortcut']),
                        border_slack=float(values.get('border_slack', RRTConfig.border_slack)),
                        border_drift=bool(values.get('border_drift', RRTConfig.border_drift)),
                        stuck_pushed_only=bool(values.get('stuck_pushed_only', RRTConfig.stuck_pushed_only)),
                        moving_margin=float(values.get('moving_margin', RRTConfig.moving_margin)),
                        push_detour=bool(values.get('push_detour', RRTConfig.push_detour)),
                        chain_guard=bool(values.get('chain_guard', RRTConfig.chain_guard)),
                        placed_guard=bool(values.get('placed_guard', RRTConfig.placed_guard)))
    except ValueError as exc:
        raise ValueError(f'planner parameters (max_samples, max_seconds, rrt_batch, steer, contact_tolerance, '
                         f'push_rollouts, push_rollout_steps, border_slack, moving_margin): {exc}') from None
    try:
        mpc = MPCConfig(replan_threshold=float(values['replan_threshold']), max_replans=int(values['max_replans']),
                        reuse_plan=bool(values['reuse_plan']),
                        border_replan=float(values.get('border_replan', MPCConfig.border_replan)),
                        max_failed_executions=int(values.get('max_failed_executions', 0)))
    except ValueError as exc:
        raise ValueError(f'controller parameters (replan_threshold, border_replan, max_replans, '
                         f'max_failed_executions): {exc}') from None
    budget_names = ('max_pushes', 'pushes_per_box', 'plans_per_box', 'max_task_seconds', 'task_seconds_per_box')
    try:
        budget = BudgetConfig(**{k: type(getattr(BudgetConfig, k))(values[k]) for k in budget_names if k in values})
    except ValueError as exc:
        raise ValueError(f'task budget parameters ({", ".join(budget_names)}): {exc}') from None
    try:
        loop = LoopConfig(command_settle_s=float(values['command_settle_s']),
                          observation_timeout_s=float(values['observation_timeout_s']),
                          max_observation_age_s=float(values['max_observation_age_s']),
                          pusher_tolerance=float(values['pusher_tolerance']))
    except ValueError as exc:
        raise ValueError(f'parameter {exc}') from None
    return PlannerSettings(rrt, mpc, envelope, loop, budget)


def task_problems(goal_names: Sequence[str], table_names: Sequence[str], table_roles: Sequence[str]) -> list[str]:
    """Why a task cannot be planned with an object table (empty: it can)."""
    problems = []
    roles = dict(zip(table_names, table_roles, strict=True))
    for name in goal_names:
        if name not in roles:
            problems.append(f'goal object {name!r} is not in the object table ({", ".join(table_names)})')
        elif roles[name] == 'pusher':
            problems.append(f'goal object {name!r} is the pusher')
    if 'pusher' not in roles.values():
        problems.append('the object table has no entry with role pusher')
    return problems


# ---------------------------------------------------------------------------------------------- silence
def silence_reason(now_s: float, last_image_s: Mapping[str, float | None], last_labels_s: Mapping[str, float | None],
                   since_s: float, timeout_s: float, last_observation_s: float | None = None) -> str:
    """Why no complete observation arrives, naming the cameras at fault.

    Args:
        now_s: current time (the clock of the other times, e.g. monotonic).
        last_image_s, last_labels_s: camera → arrival time of its last image / label image (None: never).
        since_s: when listening began (a camera that never sent anything is silent since then).
        timeout_s: a stream is silent when it sent nothing for longer than this.
        last_observation_s: arrival of the last complete observation (None: never).
    Returns e.g. ``'camera cam2 silent for 2.3 s'``, ``'no labels from cam1 for 3.0 s (is mask_node
    running?)'`` or ``'no complete observation for 2.5 s'``.
    """
    def age(t: float | None) -> float:
        return now_s - (since_s if t is None else t)

    silent = [f'camera {cam} silent for {age(t):.1f} s' for cam, t in last_image_s.items() if age(t) > timeout_s]
    if silent:
        return ', '.join(silent)
    unlabelled = [f'{cam} for {age(t):.1f} s' for cam, t in last_labels_s.items() if age(t) > timeout_s]
    if unlabelled:
        return f'no labels from {", ".join(unlabelled)} (is mask_node running?)'
    return f'no complete observation for {age(last_observation_s):.1f} s (camera stamps out of sync?)'


# ---------------------------------------------------------------------------------------------- the loop
@dataclass(frozen=True)
class Job:
    """One cycle to run: the observation, its stamp and "now" (ROS clock, s), the loop epoch it belongs to."""

    observation: object
    stamp_s: float
    now_s: float
    epoch: int
    replanning: bool


@dataclass(frozen=True)
class PusherPose:
    xyz: np.ndarray
    stamp_s: float      # header stamp, ROS clock
    arrival_s: float    # monotonic


class PlannerLoop:
    """Thread-safe state machine around a ``PlanningSession`` (see the module docstring).

    Args:
        session: the ``PlanningSession`` (only the worker thread, through ``next_job``, touches it).
        config: the loop's timing.
        enabled: initial state (the node's ``autostart``).
        now_s: the ROS clock in seconds (observation stamps and command times use it).
        monotonic: a monotonic clock in seconds (timeouts use it).
        model: the session's ``InterruptibleModel`` (aborted on pause and stop), if any.
        warn: called with a text for events worth a warning.
        reason: the initial reason (e.g. 'waiting for the calibration file ...').
    """

    def __init__(self, session, config: LoopConfig | None = None, *, enabled: bool = True,
                 now_s: Callable[[], float] = time.time, monotonic: Callable[[], float] = time.monotonic,
                 model: InterruptibleModel | None = None, warn: Callable[[str], None] | None = None,
                 reason: str = 'waiting for observations') -> None:
        self.session = session
        self.config = config or LoopConfig()
        self._now = now_s
        self._mono = monotonic
        self._model = model
        self._warn = warn or (lambda text: None)
        self._cond = threading.Condition(threading.RLock())
        self.enabled = bool(enabled)
        self.done = False
        self.epoch = 0
        self.version = 0
        self.state, self.reason, self._key = WAITING, reason, None
        self.end_reason = EndReason.NONE
        if self.enabled:
            self._set_state(WAITING, reason)
        else:
            self._set_state(PAUSED, DISABLED)
        self._pending = None
        self._pose: PusherPose | None = None
        self._last_obs_mono = monotonic()
        self._starved = False
        self._needs_reset = False
        self._new_attempt = False     # the next reset is ~/enable's: a new attempt, every budget refilled
        self._anchored = False
        self._stopped = False
        self.last_command: np.ndarray | None = None
        self.last_command_s: float | None = None
        self._unverified: np.ndarray | None = None   # the last command, until a settled pose confirmed it
        self.counts: Counter[str] = Counter()
        self.commands_sent = 0
        self.cycles = 0
        self.plans_published = 0
        self.replans = 0
        self.last_planning_s = 0.0
        self.expansions_per_second = 0.0
        self.last_cycle_s = 0.0
        self.envelope_counts: dict[str, int] = {}

    # ------------------------------------------------------------------ state
    def _set_state(self, state: PlannerState, reason: str, key=None, end: EndReason = EndReason.NONE) -> None:
        key = (state, reason if key is None else key)
        self.state, self.reason, self.end_reason = state, reason, end
        if key != self._key:
            self._key = key
            self.version += 1

    def _interrupt(self) -> None:
        """Invalidate the cycle in flight (its result is discarded) and abort its model calls."""
        self.epoch += 1
        self._pending = None
        if self._model is not None:
            self._model.abort()

    # ------------------------------------------------------------------ inputs (any thread)
    def offer_observation(self, observation) -> None:
        """A new complete observation (``MultiViewObservation``); replaces one not yet taken."""
        with self._cond:
            self.counts['observations'] += 1
            self._last_obs_mono = self._mono()
            if self._starved:
                self._starved = False
                self._needs_reset = True
                if self.enabled and not self.done:
                    self._set_state(WAITING, 'observations are back: planning afresh')
            if self._pending is not None:
                self.counts['dropped_superseded'] += 1
            self._pending = observation
            self._cond.notify_all()

    def offer_pusher_pose(self, xyz, stamp_s: float) -> bool:
        """The measured pusher position (x, y, z) m with its stamp; False (and dropped) if not finite."""
        p = np.asarray(xyz, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or not math.isfinite(stamp_s):
            with self._cond:
                self.counts['bad_pusher_poses'] += 1
            return False
        with self._cond:
            self._pose = PusherPose(p, float(stamp_s), self._mono())
        return True

    def set_enabled(self, enable: bool) -> tuple[bool, str]:
        """The ``~/enable`` service: (changed, message). True resumes with a fresh plan, False pauses."""
        with self._cond:
            if not enable:
                if not self.enabled:
                    return False, 'already disabled'
                self.enabled = False
                self._interrupt()
                self._set_state(PAUSED, DISABLED)
                return True, 'disabled: no more pusher commands'
            if self.enabled and not self.done:
                return False, 'already enabled'
            self.enabled, self.done, self._starved = True, False, False
            self._needs_reset = self._new_attempt = True
            self._interrupt()
            self._last_obs_mono = self._mono()
            self._set_state(WAITING, 'enabled: waiting for a fresh observation')
            self._cond.notify_all()
            return True, 'enabled: planning afresh from the next observation'

    def set_listening(self, reason: str = 'waiting for observations') -> None:
        """The subscriptions exist now (calibration loaded): the input timeout counts from here."""
        with self._cond:
            self._last_obs_mono = self._mono()
            if self.enabled and self.state == WAITING:
                self._set_state(WAITING, reason)

    def check_inputs(self, describe_silence: Callable[[float], str] | None = None) -> None:
        """Pause when no complete observation came for ``observation_timeout_s`` (call it periodically).

        ``describe_silence(monotonic_now)`` names what is silent (see ``silence_reason``).
        """
        with self._cond:
            if not self.enabled or self.done or self._stopped:
                return
            now = self._mono()
            idle = now - self._last_obs_mono
            if idle <= self.config.observation_timeout_s:
                return
            reason = describe_silence(now) if describe_silence else f'no observation for {idle:.1f} s'
            if not self._starved:
                self._starved = True
                self._interrupt()
                self.counts['input_pauses'] += 1
                self._warn(f'pausing: {reason}')
            self._set_state(PAUSED, reason, key='inputs')

    def time_jumped(self) -> None:
        """Stamps and the clock went back: forget what is kept by stamp and plan afresh (counted)."""
        with self._cond:
            self.counts['time_jumps'] += 1
            self._interrupt()              # the cycle in flight works on the old time line
            self._pose = None
            self.last_command_s = None
            self._unverified = None
            self._needs_reset = True
            if self.enabled and not self.done and not self._starved:
                self._set_state(WAITING, 'time went back: planning afresh')

    def stop(self) -> None:
        """Shut down: wake and release the worker, abort its cycle, publish nothing more."""
        with self._cond:
            self._stopped = True
            self._interrupt()
            self._cond.notify_all()

    @property
    def stopped(self) -> bool:
        return self._stopped

    # ------------------------------------------------------------------ the worker
    def next_job(self, timeout: float = 0.1) -> Job | None:
        """Wait up to ``timeout`` s for an observation to cycle on; None if there is none to use."""
        with self._cond:
            if self._pending is None and not self._stopped:
                self._cond.wait(timeout)
            obs, self._pending = self._pending, None
            if obs is None or self._stopped:
                return None
            if not self.enabled or self.done or self._starved:
                self.counts['dropped_inactive'] += 1
                return None
            stamp_s = obs.stamp_ns * 1e-9
            now_s = self._now()
            cfg = self.config
            if self.last_command_s is not None and stamp_s <= self.last_command_s + cfg.command_settle_s:
                self.counts['dropped_unsettled'] += 1
                return None
            if now_s - stamp_s > cfg.max_observation_age_s:
                self.counts['dropped_stale'] += 1
                return None
            if self._needs_reset:
                self._reset_session()
            elif self._anchored and self._pusher_off_command():
                self.counts['pusher_resyncs'] += 1
                self._warn(f'the measured pusher {np.round(self._pose.xyz, 4).tolist()} is '
                           f'{self._off_distance() * 100:.1f} cm from the last command '
                           f'{np.round(self._unverified, 4).tolist()}: re-anchoring and planning afresh')
                self._reset_session()
            if not self._anchored:
                problem = self._anchor()
                if problem is not None:
                    self._set_state(WAITING, problem, key='anchor')
                    return None
            replanning = self._plan_missing()
            if replanning:
                self._set_state(PLANNING, f'planning from the observation at {stamp_s:.3f} s')
            if self._model is not None:
                self._model.clear()
            return Job(obs, stamp_s, now_s, self.epoch, replanning)

    def _reset_session(self) -> None:
        # a pause, a time jump, a failed cycle or a re-anchoring plans afresh within the same attempt: the
        # task's budgets go on; only ~/enable starts a new attempt
        self.session.reset(new_attempt=self._new_attempt)
        self._needs_reset = self._new_attempt = False
        self._anchored = False
        self._unverified = None

    def _off_distance(self) -> float:
        return float(np.hypot(*(self._pose.xyz[:2] - self._unverified[:2])))

    def _pusher_off_command(self) -> bool:
        """True if a settled measured pose shows the last command was not executed (once per command)."""
        pose = self._pose
        if pose is None or self._unverified is None or self.last_command_s is None:
            return False
        if pose.stamp_s <= self.last_command_s + self.config.command_settle_s:
            return False          # not settled yet: the pusher may still be on its way
        if self._off_distance() > self.config.pusher_tolerance:
            return True
        self._unverified = None   # confirmed
        return False

    def _anchor(self) -> str | None:
        """Anchor the envelope on the measured pusher pose; the reason if that is not possible now."""
        pose = self._pose
        if pose is None:
            self.counts['skipped_no_pusher_pose'] += 1
            return NO_PUSHER_POSE
        age = self._mono() - pose.arrival_s
        if age > self.config.observation_timeout_s:
            self.counts['skipped_no_pusher_pose'] += 1
            return f'{NO_PUSHER_POSE} for {age:.1f} s'
        if self.last_command_s is not None and pose.stamp_s <= self.last_command_s + self.config.command_settle_s:
            self.counts['skipped_pusher_settling'] += 1
            return 'waiting for the pusher to settle'
        if not self.session.set_pusher_position(pose.xyz):
            self.counts['bad_pusher_poses'] += 1
            return 'the measured pusher pose is not usable'
        self._anchored = True
        return None

    def _plan_missing(self) -> bool:
        c = getattr(self.session, 'controller', None)
        plan = getattr(c, 'plan', None)
        return plan is None or getattr(c, 'index', 0) >= len(plan.actions)

    def finish(self, job: Job, result, publish_command: Callable[[np.ndarray], None],
               publish_plan: Callable[[object, float], None]) -> bool:
        """Publish what a cycle decided, unless the loop paused or stopped meanwhile (then False)."""
        with self._cond:
            if self._stopped or job.epoch != self.epoch:
                self.counts['discarded_cycles'] += 1
                return False
            self.cycles += 1
            self.last_cycle_s = float(result.cycle_seconds)
            self._snapshot_session()
            d = result.decision
            if d is not None and d.status == 'replanned' and d.plan is not None:
                self.last_planning_s = float(d.planning_seconds)
                self.expansions_per_second = float(d.plan.expansions_per_second)
                if len(d.plan.actions):
                    publish_plan(d.plan, job.stamp_s)
                    self.plans_published += 1
            status, reason = result.status, result.reason
            if result.command is not None:
                command = np.asarray(result.command, dtype=np.float64).copy()
                publish_command(command)
                self.commands_sent += 1
                self.last_command, self.last_command_s = command, self._now()
                self._unverified = command
                self._anchored = True
                steps = len(d.plan.actions) if d is not None and d.plan is not None else 0
                self._set_state(EXECUTING, f'step {d.plan_index if d else 0} of a {steps}-step plan', key='')
            elif status == 'done':
                self.done = True
                self._set_state(DONE, 'the model sees every goal object in its region', end=EndReason.SOLVED)
            elif status == 'no_plan':
                self.counts['no_plan'] += 1
                end = BUDGET_END_REASONS.get(result.budget_spent, EndReason.NONE)
                self._set_state(WAITING, f'gave up: {reason}' if end.gave_up else f'no plan found ({reason})',
                                end=end)
            elif status == 'rejected':
                self._set_state(WAITING, f'command rejected by the safety envelope ({reason})')
            elif status == 'encode_failed':
                self.counts['encode_failed'] += 1
                self._set_state(WAITING, f'observation not encoded ({reason})', key='encode_failed')
            else:
                self._set_state(WAITING, f'no command ({status}: {reason})')
            return True

    def failed(self, job: Job, error: BaseException) -> None:
        """A cycle raised (not ``CycleAborted``): plan afresh next time."""
        with self._cond:
            if isinstance(error, CycleAborted) or self._stopped or job.epoch != self.epoch:
                self.counts['aborted_cycles'] += 1
                return
            self.counts['failed_cycles'] += 1
            self._needs_reset = True
            self._set_state(WAITING, f'planning cycle failed ({type(error).__name__}: {error})', key='failed')

    def _snapshot_session(self) -> None:
        """Copy the session's counters (read later by other threads) while the worker owns the session."""
        envelope = getattr(self.session, 'envelope', None)
        if envelope is not None:
            self.envelope_counts = dict(envelope.summary())
        controller = getattr(self.session, 'controller', None)
        self.replans = int(getattr(controller, 'replans', 0))

    # ------------------------------------------------------------------ reporting
    def report(self) -> tuple[int, str, dict[str, str]]:
        """(level, message, key/values) for /diagnostics."""
        with self._cond:
            state, reason = self.state, self.reason
            intended = state in (PLANNING, EXECUTING, DONE) or (state == PAUSED and reason == DISABLED)
            level = OK if intended else WARN
            env = self.envelope_counts
            c = self.counts
            values = {
                K.STATE: state.value, K.REASON: reason, K.END_REASON: self.end_reason.value,
                K.ENABLED: str(self.enabled).lower(),
                K.COMMANDS_SENT: str(self.commands_sent),
                K.REJECTED: str(env.get('rejected', 0)),
                **{f'{K.REJECTED}_{r}': str(env.get(r, 0)) for r in ENVELOPE_REASONS},
                K.HELD_FOR_SPEED: str(env.get('held_for_speed', 0)),
                K.REPLANS: str(self.replans), K.PLANS_PUBLISHED: str(self.plans_published),
                K.LAST_PLANNING_S: f'{self.last_planning_s:.3f}',
                K.EXPANSIONS_PER_SECOND: f'{self.expansions_per_second:.1f}',
                K.CYCLES: str(self.cycles), K.LAST_CYCLE_S: f'{self.last_cycle_s:.3f}',
                K.OBSERVATIONS: str(c['observations']),
                K.DROPPED_OBSERVATIONS: str(c['dropped_superseded'] + c['dropped_unsettled'] + c['dropped_stale']
                                            + c['dropped_inactive']),
                K.DROPPED_UNSETTLED: str(c['dropped_unsettled']), K.DROPPED_STALE: str(c['dropped_stale']),
                K.SKIPPED_NO_PUSHER_POSE: str(c['skipped_no_pusher_pose']),
                K.PUSHER_RESYNCS: str(c['pusher_resyncs']), K.INPUT_PAUSES: str(c['input_pauses']),
                K.TIME_JUMPS: str(c['time_jumps']),
                K.NO_PLAN: str(c['no_plan']), K.ENCODE_FAILED: str(c['encode_failed']),
                K.FAILED_CYCLES: str(c['failed_cycles']), K.DISCARDED_CYCLES: str(c['discarded_cycles']),
                K.LAST_COMMAND: '' if self.last_command is None else ','.join(f'{v:.4f}' for v in self.last_command),
            }
            return level, f'{state}: {reason}', values
