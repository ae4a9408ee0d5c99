"""The safety envelope in front of every pusher command (docs/design.md)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from nerfdyn_common import commands
from nerfdyn_common.commands import CommandLimits, validate_command
from nerfdyn_planner import safety
from nerfdyn_planner.safety import (
    ENVELOPE_REASONS,
    FUTURE_OBSERVATION,
    NO_OBSERVATION,
    NO_REFERENCE,
    NON_FINITE,
    OFF_PUSH_HEIGHT,
    OUTSIDE_WORKSPACE,
    STALE_OBSERVATION,
    TOO_FAR,
    WRONG_FRAME,
    EnvelopeConfig,
    SafetyEnvelope,
)

H = 0.045          # push height
NOW = 100.0        # a "now" with a fresh observation (stamp NOW - 0.1)
FRESH = NOW - 0.1
ORIGIN = np.array([0.0, 0.0, H])


class SteppingClock:
    """A fake monotonic clock that moves ``step`` seconds on at every reading (1 s: the geometric
    tests never meet the speed limits); ``sleep`` moves it on too, and is recorded."""

    def __init__(self, step: float = 1.0) -> None:
        self.now, self.step, self.slept = 0.0, step, []

    def __call__(self) -> float:
        self.now += self.step
        return self.now

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.now += seconds


def envelope(reference=ORIGIN, clock: SteppingClock | None = None, **config) -> SafetyEnvelope:
    clock = clock or SteppingClock()
    env = SafetyEnvelope(EnvelopeConfig(**config), clock=clock, sleep=clock.sleep)
    if reference is not None:
        assert env.set_reference(reference)
    return env


def check(env: SafetyEnvelope, position, frame_id='world') -> str | None:
    return env.check(position, NOW, FRESH, frame_id)


# ---------------------------------------------------------------------------------------------- config
def test_defaults_match_the_simulator():
    # imports pybullet: only here, never in the module
    from nerfdyn_sim.cell import CellConfig

    cell, cfg = CellConfig(), EnvelopeConfig()
    assert cfg.workspace_min == cell.workspace_min[:2] and cfg.workspace_max == cell.workspace_max[:2]
    assert cfg.push_height == cell.push_height and cfg.max_step == cell.max_step
    assert cfg.height_tolerance == cell.limits().height_tolerance
    assert cfg.margin == 0.0 and cfg.max_observation_age_s == 5.0 and cfg.frame_id == 'world'
    # The envelope is never looser than the simulator.
    assert cfg.step_tolerance <= cell.limits().step_tolerance


def test_the_geometric_checks_are_the_simulators_not_a_copy():
    assert safety.validate_command is commands.validate_command
    assert safety.RejectionCounter is commands.RejectionCounter
    for r in commands.REJECTION_REASONS:
        assert r in ENVELOPE_REASONS
    assert len(set(ENVELOPE_REASONS)) == len(ENVELOPE_REASONS)


@pytest.mark.parametrize('kwargs, match', [
    ({'max_step': 0.0}, 'max_step must be > 0'),
    ({'max_step': -0.02}, 'max_step must be > 0'),
    ({'max_step': math.nan}, 'max_step must be a finite number'),
    ({'max_step': math.inf}, 'max_step must be a finite number'),
    ({'workspace_min': (0.2, -0.2)}, 'workspace_min must be < workspace_max on axis x'),
    ({'workspace_min': (-0.2, 0.3)}, 'workspace_min must be < workspace_max on axis y'),
    ({'workspace_max': (-0.2, 0.2)}, 'axis x'),
    ({'workspace_min': (math.nan, -0.2)}, 'workspace_min must be finite'),
    ({'workspace_max': (0.2, math.inf)}, 'workspace_max must be finite'),
    ({'workspace_min': (-0.2,)}, r'workspace_min must be \(x, y\)'),
    ({'workspace_max': (0.2, 0.2, 0.1)}, r'workspace_max must be \(x, y\)'),
    ({'margin': -0.01}, 'margin must be >= 0'),
    ({'margin': 0.2}, 'leaves no workspace'),
    ({'margin': math.nan}, 'margin must be a finite number'),
    ({'push_height': math.nan}, 'push_height must be a finite number'),
    ({'height_tolerance': -1e-3}, 'height_tolerance must be >= 0'),
    ({'max_observation_age_s': -0.5}, 'max_observation_age_s must be >= 0'),
    ({'max_observation_age_s': math.nan}, 'max_observation_age_s must be a finite number'),
    ({'max_clock_skew_s': -0.1}, 'max_clock_skew_s must be >= 0'),
    ({'step_tolerance': -1e-9}, 'step_tolerance must be >= 0'),
    ({'frame_id': ''}, 'frame_id must be a non-empty string'),
    ({'frame_id': None}, 'frame_id must be a non-empty string'),
    ({'max_step': 'far'}, 'max_step must be a finite number'),
])
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EnvelopeConfig(**kwargs)


def test_valid_configs_validate_quietly():
    EnvelopeConfig().validate()
    cfg = EnvelopeConfig(margin=0.03, max_observation_age_s=0.0, max_clock_skew_s=0.0, frame_id='table')
    cfg.validate()
    np.testing.assert_allclose(cfg.inner_min, [-0.17, -0.17])
    np.testing.assert_allclose(cfg.inner_max, [0.17, 0.17])
    assert cfg.limits().workspace_max == pytest.approx((0.17, 0.17))


# ---------------------------------------------------------------------------------------------- reasons
def test_no_reference_until_one_is_set():
    env = envelope(reference=None)
    assert env.reference is None
    assert check(env, ORIGIN) == NO_REFERENCE
    assert env.set_reference([0.0, 0.0, H])
    assert check(env, ORIGIN) is None


@pytest.mark.parametrize('angle', [0.0, math.pi / 2, math.pi, -math.pi / 2, 0.7, -2.3])
def test_exactly_one_step_is_accepted_and_a_micron_more_is_not(angle):
    start = np.array([0.013, -0.021, H])
    env = envelope(start)
    d = np.array([math.cos(angle), math.sin(angle), 0.0])
    assert check(env, start + 0.02 * d) is None                  # exactly 2 cm
    assert check(env, start + 0.020001 * d) == TOO_FAR           # 2.0001 cm
    assert check(env, start + 0.0199 * d) is None


@pytest.mark.parametrize('corner', [(-0.2, -0.2), (-0.2, 0.2), (0.2, -0.2), (0.2, 0.2), (0.2, 0.05), (-0.07, -0.2)])
def test_exactly_on_the_workspace_edge_is_inside(corner):
    edge = np.array([*corner, H])
    inward = -0.01 * np.sign(edge[:2])
    env = envelope(edge + [*inward, 0.0])
    assert check(env, edge) is None
    outward = edge.copy()
    outward[:2] += 1e-6 * np.sign(edge[:2]) * (np.abs(edge[:2]) == 0.2)
    assert check(env, outward) == OUTSIDE_WORKSPACE


def test_margin_shrinks_the_workspace():
    env = envelope(np.array([0.16, 0.16, H]), margin=0.03)
    assert check(env, [0.17, 0.17, H]) is None
    assert check(env, [0.1701, 0.16, H]) == OUTSIDE_WORKSPACE
    assert check(env, [0.16, 0.1701, H]) == OUTSIDE_WORKSPACE
    assert check(envelope(np.array([-0.16, 0.0, H]), margin=0.03), [-0.1701, 0.0, H]) == OUTSIDE_WORKSPACE


@pytest.mark.parametrize('dz, expected', [(0.0, None), (0.005, None), (-0.005, None), (0.0051, OFF_PUSH_HEIGHT),
                                          (-0.0051, OFF_PUSH_HEIGHT), (0.1, OFF_PUSH_HEIGHT)])
def test_push_height(dz, expected):
    assert check(envelope(), [0.01, 0.0, H + dz]) == expected


@pytest.mark.parametrize('index', [0, 1, 2])
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_in_each_coordinate(index, bad):
    p = [0.01, 0.0, H]
    p[index] = bad
    assert check(envelope(), p) == NON_FINITE
    assert check(envelope(), np.array(p, dtype=np.float32)) == NON_FINITE


@pytest.mark.parametrize('position', [
    (0.0, 0.0), (0.0, 0.0, H, 1.0), [], None, 'abc', [[0.0, 0.0, H]], [[0.0], [0.0, H]],
    {'x': 0.0}, object(), (0.0, 'y', H), 1e400, (0.0, 0.0, 1e400),
])
def test_malformed_positions_never_raise(position):
    assert check(envelope(), position) == NON_FINITE


@pytest.mark.parametrize('frame_id', ['map', '/world', 'World', '', None, 42, b'world'])
def test_wrong_frame(frame_id):
    assert check(envelope(), ORIGIN, frame_id=frame_id) == WRONG_FRAME


def test_frame_comes_from_the_config():
    env = envelope(frame_id='table')
    assert check(env, ORIGIN, frame_id='table') is None
    assert check(env, ORIGIN, frame_id='world') == WRONG_FRAME


def test_missing_stale_and_future_observations():
    env = envelope()
    assert env.check(ORIGIN, NOW, None) == NO_OBSERVATION
    assert env.check(ORIGIN, NOW, NOW - 5.0) is None              # exactly max_observation_age_s
    assert env.check(ORIGIN, NOW, NOW - 5.0001) == STALE_OBSERVATION
    assert env.check(ORIGIN, NOW, NOW - 60.0) == STALE_OBSERVATION
    assert env.check(ORIGIN, NOW, NOW) is None
    assert env.check(ORIGIN, NOW, NOW + 0.1) is None              # within the allowed clock skew
    assert env.check(ORIGIN, NOW, NOW + 0.1001) == FUTURE_OBSERVATION
    strict = envelope(max_observation_age_s=0.25, max_clock_skew_s=0.0)
    assert strict.check(ORIGIN, NOW, NOW - 0.25) is None
    assert strict.check(ORIGIN, NOW, NOW - 0.26) == STALE_OBSERVATION
    assert strict.check(ORIGIN, NOW, NOW + 1e-6) == FUTURE_OBSERVATION


@pytest.mark.parametrize('now, stamp', [(math.nan, NOW), (NOW, math.nan), (math.inf, NOW), (NOW, -math.inf),
                                        (None, NOW), ('now', NOW), (NOW, 'then'), (NOW, [NOW])])
def test_non_finite_times(now, stamp):
    assert envelope().check(ORIGIN, now, stamp) == NON_FINITE


def test_first_failing_check_wins():
    env = envelope(reference=None)
    assert env.check([math.nan, 0, H], math.nan, None, 'map') == NON_FINITE
    assert env.check(ORIGIN, math.nan, None, 'map') == WRONG_FRAME
    assert env.check(ORIGIN, math.nan, None) == NON_FINITE
    assert env.check(ORIGIN, NOW, None) == NO_OBSERVATION
    assert env.check(ORIGIN, NOW, NOW - 10.0) == STALE_OBSERVATION
    assert env.check([1.0, 0, H], NOW, FRESH) == NO_REFERENCE
    env.set_reference(ORIGIN)
    assert env.check([1.0, 0, 1.0], NOW, FRESH) == OUTSIDE_WORKSPACE
    assert env.check([0.1, 0, 1.0], NOW, FRESH) == OFF_PUSH_HEIGHT
    assert env.check([0.1, 0, H], NOW, FRESH) == TOO_FAR


# ---------------------------------------------------------------------------------------------- reference
def test_reference_changes_only_on_accept():
    env = envelope()
    step = np.array([0.02, 0.0, H])
    assert check(env, step) is None
    np.testing.assert_array_equal(env.reference, ORIGIN)          # check() alone moves nothing
    assert env.admit([0.5, 0.0, H], NOW, FRESH) == OUTSIDE_WORKSPACE
    assert env.admit(step, NOW, NOW - 10.0) == STALE_OBSERVATION
    assert env.admit(step, NOW, FRESH, 'map') == WRONG_FRAME
    np.testing.assert_array_equal(env.reference, ORIGIN)          # rejected commands move nothing
    assert env.admit(step, NOW, FRESH) is None
    np.testing.assert_array_equal(env.reference, step)
    assert check(env, [0.04, 0.0, H]) is None                     # measured from the new reference
    assert check(env, [-0.001, 0.0, H]) == TOO_FAR
    env.accept([0.03, 0.01, H])
    np.testing.assert_array_equal(env.reference, [0.03, 0.01, H])


def test_measurements_only_anchor_before_the_first_command():
    env = envelope()
    env.accept([0.02, 0.0, H])
    assert env.set_reference([0.15, 0.15, H])
    np.testing.assert_array_equal(env.reference, [0.02, 0.0, H])  # a command's target wins
    env.reset()
    assert env.reference is None and check(env, ORIGIN) == NO_REFERENCE
    assert env.set_reference([0.15, 0.15, H])
    assert check(env, [0.15, 0.17, H]) is None


def test_a_bad_measurement_drops_the_reference():
    env = envelope()
    assert not env.set_reference([math.nan, 0.0, H])
    assert env.reference is None and check(env, ORIGIN) == NO_REFERENCE
    assert not env.set_reference('here')
    assert not env.set_reference([0.0, 0.0])
    assert env.set_reference(ORIGIN)


def test_reference_is_a_copy():
    p = np.array([0.0, 0.0, H])
    env = envelope(p)
    p[0] = 0.15
    env.reference[0] = 0.15
    assert check(env, [0.02, 0.0, H]) is None


@pytest.mark.parametrize('bad', [[math.nan, 0.0, H], [0.0, 0.0], None, 'x'])
def test_accepting_garbage_is_a_bug(bad):
    env = envelope()
    with pytest.raises(ValueError, match='3 finite numbers'):
        env.accept(bad)
    np.testing.assert_array_equal(env.reference, ORIGIN)


def test_walking_in_steps():
    env = envelope(np.array([-0.19, 0.0, H]))
    for k in range(1, 20):
        assert env.admit([-0.19 + 0.02 * k, 0.0, H], NOW + k, NOW + k - 0.05) is None
    assert env.reference[0] == pytest.approx(0.19)
    assert env.summary()['accepted'] == 19


# ---------------------------------------------------------------------------------------------- counting
def test_summary_counts_every_reason():
    clock = SteppingClock()
    env = envelope(reference=None, clock=clock)
    env.check(ORIGIN, NOW, FRESH)                      # no reference
    env.set_reference(ORIGIN)
    env.check([math.nan, 0, H], NOW, FRESH)            # non finite
    env.check(None, NOW, FRESH)                        # non finite
    env.check([0.3, 0, H], NOW, FRESH)                 # outside
    env.check([0, 0, 0.1], NOW, FRESH)                 # off height
    env.check([0.03, 0, H], NOW, FRESH)                # too far
    env.check(ORIGIN, NOW, FRESH, 'map')               # wrong frame
    env.check(ORIGIN, NOW, None)                       # no observation
    env.check(ORIGIN, NOW, NOW - 30)                   # stale
    env.check(ORIGIN, NOW, NOW + 3)                    # future
    env.admit([0.01, 0, H], NOW, FRESH)                # accepted
    env.check([0.02, 0, H], NOW, FRESH)                # accepted
    clock.step = 0.0                                   # time stands still from here
    env.admit([0.02, 0, H], NOW, FRESH)                # accepted
    env.check([0.02, 0, H], NOW, FRESH)                # too frequent
    clock.now += 0.06
    env.check([0.035, 0, H], NOW, FRESH)               # too fast
    s = env.summary()
    assert set(s) == {'accepted', 'rejected', 'held_for_speed', *ENVELOPE_REASONS}
    assert s['accepted'] == 3 and s['rejected'] == 12 and s[NON_FINITE] == 2
    for r in ENVELOPE_REASONS:
        if r != NON_FINITE:
            assert s[r] == 1, r
    assert all(isinstance(v, int) for v in s.values())
    env.reset(clear_counts=True)
    assert env.summary()['accepted'] == 0 and env.summary()['rejected'] == 0
    env2 = envelope()
    env2.check([0.3, 0, H], NOW, FRESH)
    env2.reset()
    assert env2.summary()[OUTSIDE_WORKSPACE] == 1      # a plain reset keeps the counts


# ---------------------------------------------------------------------------------------------- clamp_step
def test_clamp_step_basics():
    env = envelope()
    np.testing.assert_allclose(env.clamp_step([0.01, 0.005]), [0.01, 0.005, H])     # near: the target itself
    far = env.clamp_step([0.1, 0.0])
    np.testing.assert_allclose(far, [0.02, 0.0, H])
    np.testing.assert_allclose(env.clamp_step([0.06, 0.08, 0.9]), [0.012, 0.016, H])  # z of a (3,) target ignored
    # A target outside is clipped into the workspace before stepping: (0.3, 0.4) heads for (0.2, 0.2).
    np.testing.assert_allclose(env.clamp_step([0.3, 0.4]), [0.02 / math.sqrt(2), 0.02 / math.sqrt(2), H])
    np.testing.assert_array_equal(env.clamp_step([0.0, 0.0]), ORIGIN)
    edge = envelope(np.array([0.195, 0.0, H]))
    np.testing.assert_allclose(edge.clamp_step([0.5, 0.0]), [0.2, 0.0, H])           # target clipped first
    assert env.clamp_step([0.1, 0.0]).dtype == np.float64


def test_clamp_step_follows_accepted_commands():
    env = envelope()
    env.accept([0.02, 0.0, H])
    np.testing.assert_allclose(env.clamp_step([0.2, 0.0]), [0.04, 0.0, H])


@pytest.mark.parametrize('target', [[math.nan, 0.0], [0.0, math.inf], [0.0], [0.0, 0.0, 0.0, 0.0], None, 'here'])
def test_clamp_step_rejects_garbage_targets(target):
    with pytest.raises(ValueError, match='target'):
        envelope().clamp_step(target)


def test_clamp_step_needs_a_reference():
    with pytest.raises(ValueError, match='no reference'):
        envelope(reference=None).clamp_step([0.0, 0.0])


def test_clamp_step_from_outside_the_shrunk_workspace_is_still_checked():
    env = envelope(np.array([0.2, 0.0, H]), margin=0.03)     # pusher measured in the margin
    cmd = env.clamp_step([0.0, 0.0])
    np.testing.assert_allclose(cmd, [0.18, 0.0, H])
    assert check(env, cmd) == OUTSIDE_WORKSPACE              # the envelope never widens itself
    env2 = envelope(np.array([0.185, 0.0, H]), margin=0.03)
    assert check(env2, env2.clamp_step([0.0, 0.0])) is None


@pytest.mark.parametrize('seed', range(12))
@pytest.mark.parametrize('config', [{}, {'margin': 0.03}, {'max_step': 0.005}, {'max_step': 0.05, 'margin': 0.01}])
def test_clamp_step_never_produces_a_rejected_command(seed, config):
    """Property: from any reference inside the (shrunk) workspace, toward any target, the command passes."""
    rng = np.random.default_rng(seed)
    cfg = EnvelopeConfig(**config)
    lo, hi = cfg.inner_min, cfg.inner_max
    sim = CommandLimits(workspace_min=(-0.2, -0.2), workspace_max=(0.2, 0.2), push_height=0.045, max_step=0.02)
    for _ in range(300):
        ref_xy = rng.uniform(lo, hi)
        if rng.random() < 0.3:   # references exactly on an edge or a corner
            axis = rng.integers(2, size=rng.integers(1, 3))
            ref_xy[axis] = np.where(rng.random(len(axis)) < 0.5, lo[axis], hi[axis])
        clock = SteppingClock()
        env = SafetyEnvelope(cfg, clock=clock, sleep=clock.sleep)
        env.set_reference([*ref_xy, H + rng.uniform(-0.005, 0.005)])
        kind = rng.random()
        if kind < 0.1:
            target = ref_xy.copy()
        elif kind < 0.4:
            target = ref_xy + rng.normal(0.0, cfg.max_step, size=2)
        else:
            target = rng.uniform(-0.6, 0.6, size=2)
        for _step in range(3):   # a few consecutive steps toward the target
            cmd = env.clamp_step(target)
            assert cmd.shape == (3,) and cmd[2] == cfg.push_height
            assert np.hypot(*(cmd[:2] - env.reference[:2])) <= cfg.max_step + 1e-12
            assert np.all(cmd[:2] >= lo) and np.all(cmd[:2] <= hi)
            # Never farther from the (clipped) target than the reference was.
            goal = np.clip(target, lo, hi)
            assert np.hypot(*(cmd[:2] - goal)) <= np.hypot(*(env.reference[:2] - goal)) + 1e-12
            if cfg.max_step <= 0.02:   # what the envelope lets through, the simulator executes
                assert validate_command(cmd, env.reference, sim) is None
            assert env.admit(cmd, NOW, FRESH) is None, (env.reference, target, cmd)
    assert env.summary()['rejected'] == 0


def test_envelope_is_never_looser_than_the_simulator():
    """Property: whatever the envelope accepts with the default config, the simulator accepts too."""
    from nerfdyn_sim.cell import CellConfig

    sim = CellConfig().limits()
    rng = np.random.default_rng(1234)
    accepted = 0
    for _ in range(3000):
        ref = np.array([*rng.uniform(-0.21, 0.21, size=2), H])
        env = envelope(ref)
        cmd = ref + [*rng.normal(0.0, 0.015, size=2), rng.normal(0.0, 0.004)]
        if rng.random() < 0.2:   # exactly one step
            a = rng.uniform(-math.pi, math.pi)
            cmd = ref + [0.02 * math.cos(a), 0.02 * math.sin(a), 0.0]
        reason = check(env, cmd)
        assert reason == validate_command(cmd, ref, EnvelopeConfig().limits())
        if reason is None:
            accepted += 1
            assert validate_command(cmd, ref, sim) is None
    assert accepted > 1000


def test_envelope_in_front_of_the_real_cell():
    """Steps from clamp_step toward far targets are accepted by the envelope and by PushingCell."""
    from nerfdyn_sim.cameras import RigConfig
    from nerfdyn_sim.cell import CellConfig, PushingCell

    with PushingCell(CellConfig(), RigConfig(width=16, height=16)) as cell:
        cell.reset(5, 1)
        env = envelope(cell.pusher_target)
        for k, target in enumerate([(0.3, 0.3), (-0.3, 0.1), (0.0, -0.3)] * 2):
            cmd = env.clamp_step(target)
            assert env.admit(cmd, NOW + k, NOW + k) is None
            res = cell.command_pusher(cmd)
            assert res.accepted, res.reason
            np.testing.assert_array_equal(cell.pusher_target, env.reference)


def test_module_imports_neither_rclpy_nor_pybullet():
    code = ('import sys\nimport nerfdyn_planner.safety\n'
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'pybullet', 'torch')"
            " or m == 'nerfdyn_sim.cell'))\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == '[]', out.stdout


# ---------------------------------------------------------------------- speed limits
def test_speed_limits_hold_a_command_that_comes_too_soon():
    clock = SteppingClock(step=0.0)                   # time moves only when the envelope sleeps
    env = envelope(clock=clock, max_speed=0.1, max_rate_hz=20.0)
    assert env.admit([0.02, 0.0, H], NOW, FRESH) is None          # the first command: no speed history
    assert env.admit([0.04, 0.0, H], NOW, FRESH) is None          # 2 cm at 0.1 m/s: held 0.2 s
    assert clock.slept == [pytest.approx(0.2)] and env.held == 1
    assert env.summary()['held_for_speed'] == 1 and env.summary()['rejected'] == 0
    assert env.check([0.04, 0.0, H], NOW, FRESH) == safety.TOO_FREQUENT     # no move, but at once
    clock.now += 0.06
    assert env.check([0.05, 0.0, H], NOW, FRESH) == safety.TOO_FAST         # 1 cm in 0.06 s
    env.reset()
    assert env.set_reference([0.04, 0.0, H]) and env.check([0.06, 0.0, H], NOW, FRESH) is None


def test_a_flood_of_small_steps_leaves_the_envelope_at_most_at_max_speed():
    clock = SteppingClock(step=0.0005)
    env = envelope(clock=clock, max_speed=0.2, max_rate_hz=20.0)
    times, xs = [], []
    x = 0.0
    for _ in range(200):
        x += 0.0001
        assert env.admit([x, 0.0, H], NOW, FRESH) is None
        times.append(clock.now)
        xs.append(x)
    t, p = np.array(times), np.array(xs)
    assert (np.diff(p) / np.diff(t) <= 0.2 + 1e-9).all() and np.diff(t).min() >= 0.05 - 1e-9


def test_speed_limits_can_be_off_and_are_validated():
    clock = SteppingClock(step=0.0)
    env = envelope(clock=clock, max_speed=0.1, limit_speed=False)
    assert env.admit([0.02, 0.0, H], NOW, FRESH) is None and env.admit([0.04, 0.0, H], NOW, FRESH) is None
    assert clock.slept == []
    for bad in (dict(max_speed=0.0), dict(max_rate_hz=float('inf')), dict(max_speed=-1.0)):
        with pytest.raises(ValueError, match='EnvelopeConfig'):
            EnvelopeConfig(**bad)
