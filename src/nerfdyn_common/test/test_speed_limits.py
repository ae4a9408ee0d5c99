"""Speed limits on pusher commands: admitted moves never outrun max_speed."""

import math

import numpy as np
import pytest

from nerfdyn_common.speed_limits import TOO_FAST, TOO_FREQUENT, SpeedLimiter, SpeedLimits


def test_limits_validate():
    for bad in (dict(max_speed=0), dict(max_speed=float('nan')), dict(max_rate_hz=-1), dict(time_slack_s=-0.1)):
        with pytest.raises(ValueError):
            SpeedLimits(**bad)


def test_first_command_is_free_then_speed_and_rate_bind():
    lim = SpeedLimiter(SpeedLimits(max_speed=0.1, max_rate_hz=20.0))
    assert lim.check((0.0, 0.0), 5.0) is None
    lim.accept((0.0, 0.0), 5.0)
    assert lim.check((0.02, 0.0), 5.1) == TOO_FAST            # 2 cm in 0.1 s = 0.2 m/s
    assert lim.wait_s((0.02, 0.0), 5.1) == pytest.approx(0.1)
    assert lim.check((0.02, 0.0), 5.2) is None
    assert lim.check((0.001, 0.0), 5.03) == TOO_FREQUENT      # slow enough, but within 1 / rate
    lim.reset()
    assert lim.check((0.02, 0.0), 5.05) is None


def test_a_flood_of_small_steps_is_held_to_the_speed():
    """500 valid 0.1 mm steps sent as fast as possible: the admitted path never outruns max_speed."""
    limits = SpeedLimits(max_speed=0.05, max_rate_hz=50.0)
    lim = SpeedLimiter(limits)
    rng = np.random.default_rng(0)
    t, pos, admitted = 0.0, np.zeros(2), []
    for _ in range(500):
        t += float(rng.uniform(0.0005, 0.002))
        target = pos + rng.normal(size=2) / 1e4
        if lim.check(target, t) is None:
            lim.accept(target, t)
            pos = target
            admitted.append((t, *pos))
    a = np.array(admitted)
    assert 1 < len(a) < 500
    speeds = np.hypot(*np.diff(a[:, 1:], axis=0).T) / np.diff(a[:, 0])
    assert speeds.max() <= limits.max_speed + 1e-9
    assert np.diff(a[:, 0]).min() >= 1 / limits.max_rate_hz - 1e-9
    # over every window the path stays within max_speed · T plus the one free first step
    for i in range(len(a)):
        for j in range(i + 1, len(a)):
            path = np.hypot(*np.diff(a[i:j + 1, 1:], axis=0).T).sum()
            assert path <= limits.max_speed * (a[j, 0] - a[i, 0]) + 1e-9


def test_slack_forgives_jitter():
    lim = SpeedLimiter(SpeedLimits(max_speed=0.2, max_rate_hz=20.0, time_slack_s=0.01))
    lim.accept((0.0, 0.0), 0.0)
    assert lim.check((0.02, 0.0), 0.095) is None              # due at 0.1 s, 5 ms early
    assert lim.check((0.02, 0.0), 0.085) == TOO_FAST
    assert math.isclose(lim.wait_s((0.02, 0.0), 0.085), 0.005, abs_tol=1e-12)
