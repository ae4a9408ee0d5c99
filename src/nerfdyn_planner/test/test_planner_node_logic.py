"""planner_node's logic without ROS (``nerfdyn_planner.planner_logic``): settings from parameters, silent
cameras, and the ``PlannerLoop`` state machine with fake clocks — on a scripted session, and closed-loop
with a real ``PlanningSession`` on a toy pushing model. The real-process tests are in
tests/test_planner_graph.py."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from nerfdyn_common.status import EndReason, PlannerKey, PlannerState
from nerfdyn_planner.budget import BudgetConfig
from nerfdyn_planner.mpc import Decision, MPCConfig
from nerfdyn_planner.planner_logic import (
    DISABLED,
    DONE,
    EXECUTING,
    NO_PUSHER_POSE,
    OK,
    PAUSED,
    PLANNING,
    WAITING,
    WARN,
    CycleAborted,
    InterruptibleModel,
    LoopConfig,
    PlannerLoop,
    settings_from_parameters,
    silence_reason,
    task_problems,
)
from nerfdyn_planner.rrt import PlanResult, RRTConfig
from nerfdyn_planner.safety import ENVELOPE_REASONS, EnvelopeConfig
from nerfdyn_planner.session import CycleResult, PlanningSession
from nerfdyn_planner.tasks import GoalRegion, Task

PARAMS = {
    'max_samples': 200, 'max_seconds': 5.0, 'rrt_batch': 8, 'seed': 3, 'steer': 0.25, 'contact_tolerance': 0.01,
    'push_rollouts': 4, 'push_rollout_steps': 30, 'shortcut': True, 'replan_threshold': 0.02, 'max_replans': 7,
    'reuse_plan': False,
    'workspace_min': [-0.2, -0.2], 'workspace_max': [0.2, 0.2], 'workspace_margin': 0.0, 'push_height': 0.045,
    'max_step': 0.0195, 'max_observation_age_s': 1.0, 'command_settle_s': 0.4, 'observation_timeout_s': 2.0,
    'pusher_tolerance': 0.005,
}


# ---------------------------------------------------------------------- settings
def test_settings_from_parameters():
    s = settings_from_parameters(PARAMS)
    assert (s.rrt.max_samples, s.rrt.max_seconds, s.rrt.batch, s.rrt.seed) == (200, 5.0, 8, 3)
    assert (s.rrt.steer, s.rrt.shortcut) == (0.25, True)
    assert (s.rrt.contact_tolerance, s.rrt.push_rollouts, s.rrt.push_rollout_steps) == (0.01, 4, 30)
    assert s.rrt.step == s.envelope.max_step == 0.0195      # planned steps are what the envelope lets through
    assert s.rrt.workspace_min == s.envelope.workspace_min == (-0.2, -0.2)
    assert (s.mpc.replan_threshold, s.mpc.max_replans, s.mpc.reuse_plan) == (0.02, 7, False)
    assert s.envelope.push_height == 0.045 and s.envelope.max_observation_age_s == 1.0
    assert s.loop == LoopConfig(0.4, 2.0, 1.0, 0.005)
    assert s.budget == BudgetConfig() and s.mpc.max_failed_executions == 0      # budgets off when not given
    assert s.rrt.border_slack == RRTConfig().border_slack                         # optional: the default
    changed = settings_from_parameters({**PARAMS, 'border_slack': 0.004, 'border_drift': True,
                                        'stuck_pushed_only': True, 'moving_margin': 0.01, 'push_detour': True,
                                        'chain_guard': True, 'placed_guard': True}).rrt
    assert (changed.border_slack, changed.border_drift, changed.stuck_pushed_only) == (0.004, True, True)
    assert changed.moving_margin == 0.01 and s.rrt.moving_margin == 0.0
    assert changed.push_detour and not s.rrt.push_detour
    assert changed.chain_guard and not s.rrt.chain_guard
    assert changed.placed_guard and not s.rrt.placed_guard
    b = settings_from_parameters({**PARAMS, 'pushes_per_box': 40, 'plans_per_box': 4, 'max_task_seconds': 600,
                                  'max_failed_executions': 10})
    assert b.budget == BudgetConfig(pushes_per_box=40, plans_per_box=4, max_task_seconds=600.0)
    assert b.mpc.max_failed_executions == 10
    assert s.mpc.border_replan == 0.0
    assert settings_from_parameters({**PARAMS, 'border_replan': 0.005}).mpc.border_replan == 0.005


@pytest.mark.parametrize('change,text', [
    ({'workspace_min': [0.0]}, 'workspace_min'),
    ({'workspace_max': [0.2, float('nan')]}, 'workspace_max'),
    ({'workspace_min': [0.3, -0.2]}, 'workspace_min must be < workspace_max'),
    ({'workspace_margin': 0.3}, 'leaves no workspace'),
    ({'max_samples': 0}, 'max_samples'),
    ({'steer': 1.5}, 'steer'),
    ({'push_rollouts': -1}, 'push_rollouts'),
    ({'contact_tolerance': -0.01}, 'contact_tolerance'),
    ({'replan_threshold': 0.0}, 'replan_threshold'),
    ({'replan_threshold': float('inf')}, 'replan_threshold'),
    ({'border_replan': float('nan')}, 'border_replan'),
    ({'max_replans': 0}, 'max_replans'),
    ({'observation_timeout_s': 0.0}, 'observation_timeout_s'),
    ({'pushes_per_box': -2}, 'pushes_per_box'),
    ({'max_failed_executions': -1}, 'max_failed_executions'),
    ({'border_slack': -0.001}, 'border_slack'),
    ({'moving_margin': -0.01}, 'moving_margin'),
    ({'border_replan': -0.01}, 'border_replan'),
])
def test_bad_parameters_name_the_parameter(change, text):
    with pytest.raises(ValueError, match=text):
        settings_from_parameters({**PARAMS, **change})


def test_task_problems():
    names, roles = ('red', 'blue', 'yellow'), ('pusher', 'object', 'object')
    assert task_problems(['blue', 'yellow'], names, roles) == []
    problems = task_problems(['blue', 'cyan', 'red'], names, roles)
    assert len(problems) == 2 and "'cyan' is not in the object table" in problems[0] and 'is the pusher' in problems[1]
    assert 'no entry with role pusher' in task_problems(['blue'], names, ('object',) * 3)[0]


def test_silence_reason_names_the_silent_camera():
    images = {'cam0': 9.9, 'cam1': 9.9, 'cam2': 7.7, 'cam3': 9.9}
    labels = dict(images)
    assert silence_reason(10.0, images, labels, 0.0, 2.0) == 'camera cam2 silent for 2.3 s'
    # never received: silent since listening began
    assert silence_reason(10.0, {**images, 'cam3': None}, labels, 5.0, 2.0) == \
        'camera cam2 silent for 2.3 s, camera cam3 silent for 5.0 s'
    # the images come but one camera's labels do not (mask_node)
    text = silence_reason(10.0, {c: 9.9 for c in images}, {**labels, 'cam2': 9.9, 'cam1': None}, 6.0, 2.0)
    assert text == 'no labels from cam1 for 4.0 s (is mask_node running?)'
    # everything arrives but never pairs up
    assert 'no complete observation for 3.0 s' in silence_reason(10.0, {c: 9.9 for c in images},
                                                                 {c: 9.9 for c in images}, 0.0, 2.0, 7.0)


# ---------------------------------------------------------------------- scripted session
class Clock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


@dataclass
class FakeController:
    plan: object = None
    index: int = 0
    replans: int = 0


@dataclass
class FakeEnvelope:
    counts: dict = field(default_factory=lambda: {'accepted': 0, 'rejected': 0})

    def summary(self) -> dict:
        return dict(self.counts)


class FakeSession:
    """Records what the loop does to the session; ``cycle`` is not used (tests call ``finish`` directly)."""

    def __init__(self):
        self.controller, self.envelope = FakeController(), FakeEnvelope()
        self.resets, self.new_attempts, self.anchors = 0, 0, []

    def reset(self, new_attempt: bool = True):
        self.resets += 1
        self.new_attempts += int(new_attempt)
        self.controller.plan, self.controller.index = None, 0

    def set_pusher_position(self, xyz):
        self.anchors.append(np.asarray(xyz, dtype=float))
        return True


def _obs(stamp_s: float):
    return SimpleNamespace(stamp_ns=round(stamp_s * 1e9))


def _plan(n: int = 3) -> PlanResult:
    return PlanResult(False, np.full((n, 2), 0.01), np.zeros((n + 1, 2, 2)), np.cumsum(np.full((n + 1, 2), 0.01), 0),
                      [], 1, 50, 49, 0.5)


def _command_result(xyz=(0.0, 0.0, 0.045), status='replanned', n=3) -> CycleResult:
    plan = _plan(n)
    d = Decision(np.array([0.01, 0.01]), status, plan, 1, 0.5 if status == 'replanned' else 0.0)
    return CycleResult(np.array(xyz, dtype=float), status, None, d, 0.1, 0.7)


class Loop:
    """A PlannerLoop on a FakeSession with fake clocks (ROS time = monotonic here) and recording publishers."""

    def __init__(self, enabled=True, **cfg):
        self.clock = Clock()
        self.session = FakeSession()
        self.model = InterruptibleModel(SimpleNamespace(encode_observation=lambda o: o, step_batch=lambda s, a: s))
        self.warnings = []
        self.loop = PlannerLoop(self.session, LoopConfig(**cfg), enabled=enabled, now_s=self.clock,
                                monotonic=self.clock, model=self.model, warn=self.warnings.append)
        self.loop.set_listening()
        self.commands, self.plans = [], []

    def finish(self, job, result):
        return self.loop.finish(job, result, self.commands.append, lambda p, s: self.plans.append((p, s)))

    def job(self, stamp_s=None, pose=(0.0, -0.1, 0.045)):
        """Offer a pose and an observation stamped ``stamp_s`` (default: now - 0.05) and take the job."""
        if pose is not None:
            self.loop.offer_pusher_pose(pose, self.clock.t - 0.01)
        self.loop.offer_observation(_obs(self.clock.t - 0.05 if stamp_s is None else stamp_s))
        return self.loop.next_job(0.0)


def test_the_newest_observation_wins_and_older_ones_are_dropped():
    t = Loop()
    t.loop.offer_pusher_pose((0.0, -0.1, 0.045), t.clock.t)
    for k in range(3):
        t.loop.offer_observation(_obs(t.clock.t - 0.3 + 0.1 * k))
    job = t.loop.next_job(0.0)
    assert job.stamp_s == pytest.approx(t.clock.t - 0.1) and job.replanning and job.now_s == t.clock.t
    assert t.loop.counts['dropped_superseded'] == 2 and t.loop.next_job(0.0) is None
    assert t.loop.state == PLANNING


def test_no_cycle_without_a_measured_pusher_pose_and_the_first_command_is_anchored_on_it():
    t = Loop()
    assert t.job(pose=None) is None
    assert (t.loop.state, t.loop.reason) == (WAITING, NO_PUSHER_POSE)
    assert t.loop.counts['skipped_no_pusher_pose'] == 1 and t.session.anchors == []
    job = t.job(pose=(0.01, -0.1, 0.045))
    assert job is not None and len(t.session.anchors) == 1
    np.testing.assert_allclose(t.session.anchors[0], [0.01, -0.1, 0.045])
    assert t.finish(job, _command_result((0.02, -0.1, 0.045)))
    assert t.commands[0].tolist() == [0.02, -0.1, 0.045] and t.loop.state == EXECUTING
    assert len(t.plans) == 1 and t.loop.last_planning_s == 0.5 and t.loop.expansions_per_second == 98.0
    # a stale pose is no anchor either: after a reset (enable) with the pose 3 s old
    t.loop.set_enabled(False)
    t.loop.set_enabled(True)
    t.clock.t += 3.0
    t.loop.offer_observation(_obs(t.clock.t - 0.05))
    assert t.loop.next_job(0.0) is None and t.loop.reason == f'{NO_PUSHER_POSE} for 3.0 s'


def test_observations_before_the_command_settled_or_too_old_are_dropped():
    t = Loop(command_settle_s=0.4, max_observation_age_s=1.0)
    job = t.job()
    t.finish(job, _command_result((0.0, -0.1, 0.045)))
    sent = t.clock.t
    t.clock.t += 0.3
    assert t.job(stamp_s=sent + 0.25) is None and t.loop.counts['dropped_unsettled'] == 1
    t.clock.t += 2.0
    assert t.job(stamp_s=sent + 0.5) is None and t.loop.counts['dropped_stale'] == 1
    job = t.job(stamp_s=t.clock.t - 0.1)
    assert job is not None and t.session.resets == 0      # same plan, no re-anchoring
    assert len(t.session.anchors) == 1


def test_disable_discards_the_cycle_in_flight_and_enable_plans_afresh():
    t = Loop()
    job = t.job()
    assert t.loop.set_enabled(False) == (True, 'disabled: no more pusher commands')
    assert t.model.aborted
    with pytest.raises(CycleAborted):
        t.model.step_batch([], None)
    assert not t.finish(job, _command_result()) and t.commands == [] and t.plans == []
    assert (t.loop.state, t.loop.reason) == (PAUSED, DISABLED) and t.loop.report()[0] == OK
    assert t.job() is None and t.loop.counts['dropped_inactive'] == 1
    assert t.loop.set_enabled(False) == (False, 'already disabled')
    assert t.loop.set_enabled(True)[0] and t.loop.state == WAITING
    assert t.loop.set_enabled(True) == (False, 'already enabled')
    job = t.job()
    assert job is not None and t.session.resets == 1 and len(t.session.anchors) == 2 and not t.model.aborted
    assert t.session.new_attempts == 1, '~/enable starts a new attempt: every budget refilled'
    assert t.finish(job, _command_result()) and len(t.commands) == 1


def test_starting_disabled():
    t = Loop(enabled=False)
    assert (t.loop.state, t.loop.reason) == (PAUSED, DISABLED)
    assert t.job() is None and t.commands == []


def test_silent_inputs_pause_naming_the_camera_and_their_return_resumes_afresh():
    t = Loop(observation_timeout_s=2.0)
    job = t.job()
    t.finish(job, _command_result())
    version = t.loop.version
    t.clock.t += 1.5
    t.loop.check_inputs(lambda now: 'camera cam2 silent for 1.5 s')
    assert t.loop.state == EXECUTING                         # not yet
    t.loop.offer_pusher_pose((0.0, -0.1, 0.045), t.clock.t)
    job = t.loop.next_job(0.0)
    assert job is None
    t.clock.t += 0.7
    t.loop.check_inputs(lambda now: f'camera cam2 silent for {now - 98.0:.1f} s')
    assert (t.loop.state, t.loop.reason) == (PAUSED, 'camera cam2 silent for 4.2 s')
    assert t.loop.version > version and t.loop.report()[0] == WARN and t.model.aborted
    assert t.loop.counts['input_pauses'] == 1 and t.warnings == ['pausing: camera cam2 silent for 4.2 s']
    # the reason is refreshed without counting as a new state
    v = t.loop.version
    t.clock.t += 1.0
    t.loop.check_inputs(lambda now: 'camera cam2 silent for 5.2 s')
    assert t.loop.version == v and t.loop.reason.endswith('5.2 s') and t.loop.counts['input_pauses'] == 1
    # observations are back: fresh plan (reset + re-anchor) from the next one
    job = t.job()
    assert job is not None and t.session.resets == 1 and len(t.session.anchors) == 2 and job.replanning
    assert t.session.new_attempts == 0, 'a pause is no new attempt: the budgets go on'


def test_done_stops_the_cycles_until_enabled_again():
    t = Loop()
    job = t.job()
    assert t.finish(job, CycleResult(None, 'done', None, Decision(None, 'done', None, 0)))
    assert t.loop.state == DONE and t.loop.done
    assert t.loop.report()[2][PlannerKey.END_REASON] == EndReason.SOLVED
    t.clock.t += 1.0
    assert t.job() is None
    t.clock.t += 5.0
    t.loop.check_inputs(lambda now: 'silent')                # done: never paused for silence
    assert t.loop.state == DONE
    assert t.loop.set_enabled(True)[0]
    assert t.job() is not None and t.session.resets == 1


@pytest.mark.parametrize('status,reason,text', [
    ('no_plan', 'replan budget spent', 'no plan found (replan budget spent)'),
    ('rejected', 'stale_observation', 'command rejected by the safety envelope (stale_observation)'),
    ('encode_failed', 'the pusher is not visible', 'observation not encoded (the pusher is not visible)'),
])
def test_cycles_without_a_command(status, reason, text):
    t = Loop()
    job = t.job()
    assert t.finish(job, CycleResult(None, status, reason, None))
    assert (t.loop.state, t.loop.reason) == (WAITING, text) and t.commands == []
    assert t.loop.report()[2][PlannerKey.END_REASON] == EndReason.NONE


@pytest.mark.parametrize('budget, end', [('plans', 'replan_budget_spent'), ('pushes', 'push_budget_spent'),
                                         ('seconds', 'time_budget_spent'), ('failed_executions', 'execution_failed')])
def test_a_spent_budget_is_an_end_reason_and_a_new_state_clears_it(budget, end):
    t = Loop()
    spent = Decision(None, 'no_plan', None, 0, 0.0, 0.0, {'reason': 'spent', 'budget_spent': budget})
    assert t.finish(t.job(), CycleResult(None, 'no_plan', f'{budget} spent', spent, budget_spent=budget))
    values = t.loop.report()[2]
    assert values[PlannerKey.STATE] == PlannerState.WAITING == 'waiting'
    assert values[PlannerKey.END_REASON] == end and EndReason(end).gave_up
    assert values[PlannerKey.REASON] == f'gave up: {budget} spent'
    assert t.loop.set_enabled(False)[0]
    assert t.loop.report()[2][PlannerKey.END_REASON] == EndReason.NONE


def test_a_pusher_that_did_not_reach_its_command_is_re_anchored():
    t = Loop(pusher_tolerance=0.005, command_settle_s=0.4)
    t.finish(t.job(pose=(0.0, -0.1, 0.045)), _command_result((0.0195, -0.1, 0.045)))
    t.clock.t += 0.6
    # the pose after settling is where the pusher was: the command was not executed
    job = t.job(pose=(0.0, -0.1, 0.045))
    assert job is not None and t.loop.counts['pusher_resyncs'] == 1 and t.session.resets == 1
    assert t.session.new_attempts == 0                        # re-anchored within the same attempt
    np.testing.assert_allclose(t.session.anchors[-1], [0.0, -0.1, 0.045])
    assert 'cm from the last command' in t.warnings[-1]
    # within tolerance after the next command: confirmed once, no more resets
    t.finish(job, _command_result((0.0, -0.0805, 0.045)))
    for _ in range(3):
        t.clock.t += 0.6
        assert t.job(pose=(0.001, -0.0805, 0.045)) is not None
    assert t.loop.counts['pusher_resyncs'] == 1 and t.session.resets == 1


def test_failed_and_aborted_cycles():
    t = Loop()
    job = t.job()
    t.loop.failed(job, CycleAborted('x'))
    assert t.loop.counts['aborted_cycles'] == 1 and t.loop.state == PLANNING
    t.loop.failed(job, RuntimeError('boom'))
    assert t.loop.counts['failed_cycles'] == 1 and 'RuntimeError: boom' in t.loop.reason
    assert t.job() is not None and t.session.resets == 1      # planned afresh


def test_report_values():
    t = Loop()
    t.session.envelope.counts = {'accepted': 3, 'rejected': 2, 'stale_observation': 2}
    t.finish(t.job(), _command_result())
    level, message, values = t.loop.report()
    assert level == OK and message.startswith('executing: step 1 of a 3-step plan')
    assert values['state'] == EXECUTING and values['commands_sent'] == '1' and values['rejected'] == '2'
    assert all(f'rejected_{r}' in values for r in ENVELOPE_REASONS) and values['rejected_stale_observation'] == '2'
    assert values['last_planning_s'] == '0.500' and values['expansions_per_second'] == '98.0'
    assert values['last_command'] == '0.0000,0.0000,0.0450' and values['enabled'] == 'true'


def test_stop_releases_a_waiting_worker():
    t = Loop()
    got = []
    worker = threading.Thread(target=lambda: got.append(t.loop.next_job(30.0)))
    worker.start()
    t.loop.stop()
    worker.join(5.0)
    assert not worker.is_alive() and got == [None] and t.loop.stopped


# ---------------------------------------------------------------------- closed loop, real session, toy model
@dataclass
class ToyState:
    com: torch.Tensor          # (m, 3)
    labels: torch.Tensor       # (m,)
    pusher: int = 0


class ToyModel:
    """The pusher (label 1) shoves a disc (label 2) it overlaps so that they just touch; encode reads the
    true centers an observation carries."""

    r, rp = 0.025, 0.015

    def encode_observation(self, obs):
        return ToyState(torch.tensor(obs.com, dtype=torch.float32), torch.tensor([1, 2]))

    def step_batch(self, states, actions):
        out = []
        for s, a in zip(states, actions, strict=True):
            com = s.com.clone()
            com[0, :2] += a
            d = com[1, :2] - com[0, :2]
            if float(d.norm()) < self.r + self.rp:
                com[1, :2] = com[0, :2] + d / max(float(d.norm()), 1e-9) * (self.r + self.rp)
            out.append(ToyState(com, s.labels, 0))
        return out


def test_closed_loop_with_a_real_session_reaches_the_goal_with_safe_steps():
    model = ToyModel()
    task = Task({'blue': GoalRegion('blue', 0.05, -0.05, 0.15, 0.05)})
    settings = settings_from_parameters({**PARAMS, 'max_samples': 1500, 'max_seconds': 20.0})
    wrapped = InterruptibleModel(model)
    session = PlanningSession(wrapped, task, ('red', 'blue'), settings.rrt, MPCConfig(max_replans=10),
                              settings.envelope)
    clock = Clock()
    loop = PlannerLoop(session, settings.loop, now_s=clock, monotonic=clock, model=wrapped)
    loop.set_listening()
    world = np.array([[-0.07, 0.0, 0.045], [0.0, 0.0, 0.025]])      # the "cell": pusher, disc
    commands, previous = [], world[0].copy()

    def execute(cmd):
        nonlocal world
        assert np.all(np.isfinite(cmd)) and abs(cmd[2] - 0.045) < 1e-9
        assert np.all(np.abs(cmd[:2]) <= 0.2) and np.hypot(*(cmd[:2] - previous[:2])) <= 0.0195 + 1e-9
        state = model.step_batch([ToyState(torch.tensor(world, dtype=torch.float32), torch.tensor([1, 2]))],
                                 torch.tensor((cmd[:2] - world[0, :2])[None], dtype=torch.float32))[0]
        world = state.com.numpy().astype(np.float64)
        commands.append(cmd)

    for _ in range(40):
        clock.t += 0.5
        loop.offer_pusher_pose(world[0], clock.t)
        loop.offer_observation(SimpleNamespace(stamp_ns=round(clock.t * 1e9), com=world.copy()))
        job = loop.next_job(0.0)
        if job is None:
            if loop.state == DONE:
                break
            continue
        result = session.cycle(job.observation, job.now_s, job.stamp_s)
        loop.finish(job, result, lambda c: (execute(c), previous.__setitem__(slice(None), c)), lambda p, s: None)
    assert loop.state == DONE, (loop.state, loop.reason)
    assert task.goals['blue'].contains(world[1, :2])
    assert loop.commands_sent == len(commands) >= 2 and loop.plans_published >= 1
    assert isinstance(settings.rrt, RRTConfig) and isinstance(settings.envelope, EnvelopeConfig)


def test_time_going_back_forgets_the_old_time_line_and_plans_afresh():
    t = Loop(command_settle_s=0.4)
    job = t.job()
    t.finish(job, _command_result((0.0, -0.1, 0.045)))
    in_flight = t.job(stamp_s=t.clock.t + 0.5)        # a cycle on the old time line
    t.clock.t -= 50.0                                  # the bag (and /clock) start over
    t.loop.time_jumped()
    assert t.loop.counts['time_jumps'] == 1 and t.loop.state == WAITING and 'time went back' in t.loop.reason
    assert in_flight is not None and not t.finish(in_flight, _command_result())   # its result is discarded
    # the new time line's observations are neither "before the last command" nor stale; a fresh plan
    job = t.job()
    assert job is not None and job.replanning and t.session.resets == 1
    assert t.loop.counts['dropped_unsettled'] == 0
    assert t.loop.report()[2]['time_jumps'] == '1'
