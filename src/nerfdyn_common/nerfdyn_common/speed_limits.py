"""Speed and rate limits on pusher commands (a bound a Panda's Cartesian controller needs).

Each pusher command is a short straight move from the last accepted command. A command at time t
is admitted only if the move, executed since the previous admitted command at t_prev, stays within
``max_speed``: |p - p_prev| <= max_speed · (t - t_prev), and if t - t_prev >= 1 / ``max_rate_hz``.
So over any time window T the pusher is commanded at most ``max_speed`` · T plus one step further
(the first command after an idle spell may use the whole step). The planner holds a command until it
is admissible; the simulator (and a real cell's driver) rejects and counts one that is not.

Pure module: no rclpy, no torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TOO_FAST = 'too_fast'            # the move would exceed max_speed since the previous command
TOO_FREQUENT = 'too_frequent'    # less than 1 / max_rate_hz after the previous command
SPEED_REASONS = (TOO_FAST, TOO_FREQUENT)

# ISO 10218's reduced speed for a robot near people, 250 mm/s: the simulator's and a real cell's bound.
DEFAULT_MAX_SPEED = 0.25
DEFAULT_MAX_RATE_HZ = 20.0


@dataclass(frozen=True)
class SpeedLimits:
    """``max_speed`` (m/s, > 0) and ``max_rate_hz`` (> 0) of admitted commands; ``time_slack_s``
    forgives that much jitter in the interval (messages delivered a little early or bunched)."""

    max_speed: float = DEFAULT_MAX_SPEED
    max_rate_hz: float = DEFAULT_MAX_RATE_HZ
    time_slack_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ('max_speed', 'max_rate_hz'):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
        if not (math.isfinite(self.time_slack_s) and self.time_slack_s >= 0):
            raise ValueError(f'time_slack_s must be >= 0, got {self.time_slack_s!r}')


class SpeedLimiter:
    """Remembers the last admitted command (position xy, time) and judges the next one."""

    def __init__(self, limits: SpeedLimits | None = None) -> None:
        self.limits = limits or SpeedLimits()
        self._last: tuple[float, float, float] | None = None     # x, y, t

    def reset(self) -> None:
        """Forget the last command (a new scene, or a restart: the next one is judged by geometry alone)."""
        self._last = None

    def wait_s(self, position, now_s: float) -> float:
        """Seconds from ``now_s`` until a move to ``position`` (x, y, ...) becomes admissible (0: now)."""
        if self._last is None:
            return 0.0
        x, y, t = self._last
        distance = math.hypot(float(position[0]) - x, float(position[1]) - y)
        earliest = t + max(distance / self.limits.max_speed, 1.0 / self.limits.max_rate_hz) - self.limits.time_slack_s
        return max(0.0, earliest - now_s)

    def check(self, position, now_s: float) -> str | None:
        """``None`` if a command to ``position`` at ``now_s`` is within the limits, else the reason."""
        if self._last is None or self.wait_s(position, now_s) <= 0.0:
            return None
        elapsed = now_s - self._last[2]
        return TOO_FREQUENT if elapsed < 1.0 / self.limits.max_rate_hz - self.limits.time_slack_s else TOO_FAST

    def accept(self, position, now_s: float) -> None:
        """Record an admitted command."""
        self._last = (float(position[0]), float(position[1]), float(now_s))
