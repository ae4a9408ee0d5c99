"""The safety envelope in front of every pusher command the planner publishes (docs/design.md).

A command is accepted only if it is three finite numbers in the world frame, inside the (optionally
shrunk) workspace footprint, at the push height, at most one step (2 cm) from the last accepted
command, within the pusher's speed and command-rate limits (``admit`` holds a command that comes too
soon until it may go, at most one step's time), and computed from an observation that is neither
missing nor stale. The geometric part is
``nerfdyn_common.commands.validate_command``, the same function the simulator runs on every command it
receives, so the planner never publishes a command the simulator would reject for geometry.

Pure module: numpy and ``nerfdyn_common.commands`` (numpy only) — no rclpy, no pybullet.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nerfdyn_common import cell
from nerfdyn_common.commands import (
    NON_FINITE,
    OFF_PUSH_HEIGHT,
    OUTSIDE_WORKSPACE,
    REJECTION_REASONS,
    TOO_FAR,
    WRONG_FRAME,
    CommandLimits,
    RejectionCounter,
    validate_command,
)
from nerfdyn_common.speed_limits import SPEED_REASONS, TOO_FAST, TOO_FREQUENT, SpeedLimiter, SpeedLimits
from nerfdyn_common.topics import WORLD_FRAME

NO_REFERENCE = 'no_reference'              # neither an accepted command nor a measured pusher position yet
NO_OBSERVATION = 'no_observation'          # the command was not computed from any observation
STALE_OBSERVATION = 'stale_observation'    # the observation is older than max_observation_age_s
FUTURE_OBSERVATION = 'future_observation'  # stamped ahead of "now" by more than the clock skew allowed
ENVELOPE_REASONS = (*REJECTION_REASONS, *SPEED_REASONS, NO_REFERENCE, NO_OBSERVATION, STALE_OBSERVATION,
                    FUTURE_OBSERVATION)

__all__ = [
    'ENVELOPE_REASONS',
    'FUTURE_OBSERVATION',
    'NON_FINITE',
    'NO_OBSERVATION',
    'NO_REFERENCE',
    'OFF_PUSH_HEIGHT',
    'OUTSIDE_WORKSPACE',
    'STALE_OBSERVATION',
    'TOO_FAR',
    'TOO_FAST',
    'TOO_FREQUENT',
    'WRONG_FRAME',
    'EnvelopeConfig',
    'EnvelopeCounter',
    'SafetyEnvelope',
]


@dataclass(frozen=True)
class EnvelopeConfig:
    """Limits of the safety envelope (meters, seconds).

    The defaults are the cell's (``nerfdyn_common.cell``: workspace footprint, push height, step).

    Attributes:
        workspace_min, workspace_max: (x, y) corners of the workspace footprint in the world frame.
        margin: the accepted region is the workspace shrunk by this much on every side (>= 0).
        push_height: z of the pusher's center while pushing.
        height_tolerance: allowed |z - push_height|.
        max_step: longest allowed xy move from the last accepted command (> 0).
        max_observation_age_s: oldest observation (now - stamp) a command may come from (>= 0).
        max_clock_skew_s: how far an observation stamp may lie in the future of "now" (>= 0)
            before the two clocks are taken to disagree (then no age check is meaningful).
        frame_id: the only frame commands may be expressed in.
        max_speed: fastest pusher motion (m/s) the commands may ask for; below the simulator's (and a
            real cell driver's) 0.25 m/s, so its own limit never rejects what the planner sends.
        max_rate_hz: most commands per second.
        limit_speed: False turns the two limits above off, for a cell that executes each command before
            the next is computed (plan_benchmark's in-process simulator).
        step_tolerance: float slack on max_step, so that an exact 2 cm step is accepted; far below
            the 1e-6 m the simulator allows, so the envelope is never looser than the simulator.
    """

    workspace_min: tuple[float, float] = cell.WORKSPACE_XY[0]
    workspace_max: tuple[float, float] = cell.WORKSPACE_XY[1]
    margin: float = 0.0
    push_height: float = cell.PUSH_HEIGHT
    height_tolerance: float = 0.005
    max_step: float = cell.MAX_STEP
    max_observation_age_s: float = 5.0
    max_clock_skew_s: float = 0.1
    frame_id: str = WORLD_FRAME
    step_tolerance: float = 1e-9
    max_speed: float = 0.2
    max_rate_hz: float = 20.0
    limit_speed: bool = True

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field that makes no sense."""
        for name in ('workspace_min', 'workspace_max'):
            value = getattr(self, name)
            if len(value) != 2:
                raise ValueError(f'EnvelopeConfig.{name} must be (x, y), got {value!r}')
            if not all(_is_finite_number(v) for v in value):
                raise ValueError(f'EnvelopeConfig.{name} must be finite numbers, got {value!r}')
        for name in ('margin', 'push_height', 'height_tolerance', 'max_step', 'max_observation_age_s',
                     'max_clock_skew_s', 'step_tolerance'):
            if not _is_finite_number(getattr(self, name)):
                raise ValueError(f'EnvelopeConfig.{name} must be a finite number, got {getattr(self, name)!r}')
        if self.max_step <= 0:
            raise ValueError(f'EnvelopeConfig.max_step must be > 0 m, got {self.max_step}')
        for name in ('margin', 'height_tolerance', 'max_observation_age_s', 'max_clock_skew_s', 'step_tolerance'):
            if getattr(self, name) < 0:
                raise ValueError(f'EnvelopeConfig.{name} must be >= 0, got {getattr(self, name)}')
        for axis in (0, 1):
            lo, hi = self.workspace_min[axis], self.workspace_max[axis]
            if lo >= hi:
                raise ValueError(f'EnvelopeConfig: workspace_min must be < workspace_max on axis {"xy"[axis]}, '
                                 f'got {lo} >= {hi}')
            if lo + self.margin >= hi - self.margin:
                raise ValueError(f'EnvelopeConfig.margin {self.margin} m leaves no workspace on axis {"xy"[axis]} '
                                 f'({lo}..{hi})')
        if not isinstance(self.frame_id, str) or not self.frame_id:
            raise ValueError(f'EnvelopeConfig.frame_id must be a non-empty string, got {self.frame_id!r}')
        try:
            self.speed_limits()
        except ValueError as exc:
            raise ValueError(f'EnvelopeConfig: {exc}') from None

    def speed_limits(self) -> SpeedLimits:
        return SpeedLimits(max_speed=self.max_speed, max_rate_hz=self.max_rate_hz)

    @property
    def inner_min(self) -> np.ndarray:
        """(2,) lower corner of the accepted region: the workspace shrunk by ``margin``."""
        return np.asarray(self.workspace_min, dtype=np.float64) + self.margin

    @property
    def inner_max(self) -> np.ndarray:
        """(2,) upper corner of the accepted region."""
        return np.asarray(self.workspace_max, dtype=np.float64) - self.margin

    def limits(self) -> CommandLimits:
        """The simulator's command limits for the shrunk workspace (what ``validate_command`` checks)."""
        return CommandLimits(
            workspace_min=tuple(float(v) for v in self.inner_min),
            workspace_max=tuple(float(v) for v in self.inner_max),
            push_height=float(self.push_height),
            max_step=float(self.max_step),
            height_tolerance=float(self.height_tolerance),
            step_tolerance=float(self.step_tolerance),
        )


def _is_finite_number(value) -> bool:
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


class EnvelopeCounter(RejectionCounter):
    """The simulator's ``RejectionCounter`` with the envelope's extra reasons in its summary."""

    def summary(self) -> dict[str, int]:
        return {'accepted': self.accepted, 'rejected': self.total_rejected,
                **{r: self.rejected.get(r, 0) for r in ENVELOPE_REASONS}}


class SafetyEnvelope:
    """Checks pusher commands against an ``EnvelopeConfig`` and remembers the last accepted one.

    Typical use in the planner::

        env = SafetyEnvelope(EnvelopeConfig())
        env.set_reference(measured_pusher_xyz)        # once, before the first command
        cmd = env.clamp_step(waypoint_xy)             # (3,) a safe step toward the waypoint
        if env.check(cmd, now_s, observation.stamp_s) is None:
            publish(cmd)
            env.accept(cmd)

    ``admit`` does the last three lines' check-and-accept in one call, and holds a command that would
    outrun the speed limits until it may go. Speed is measured on ``clock`` (monotonic seconds), not on
    the observation clock, which may be a replayed bag's.
    """

    def __init__(self, config: EnvelopeConfig | None = None, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.config = config or EnvelopeConfig()
        self.config.validate()   # a config built with object.__setattr__ tricks still gets checked
        self.speed = SpeedLimiter(self.config.speed_limits())
        self._clock, self._sleep = clock, sleep
        self.held = 0                                  # commands held back for the speed limits
        self.held_seconds = 0.0
        self._limits = self.config.limits()
        self._lo = self.config.inner_min
        self._hi = self.config.inner_max
        self._accepted: np.ndarray | None = None
        self._measured: np.ndarray | None = None
        self.counter = EnvelopeCounter()

    # ------------------------------------------------------------------ reference
    @property
    def reference(self) -> np.ndarray | None:
        """(3,) the last accepted command, else the last measured pusher position, else ``None``."""
        ref = self._accepted if self._accepted is not None else self._measured
        return None if ref is None else ref.copy()

    def set_reference(self, position) -> bool:
        """Set the measured pusher position (x, y, z) in meters, used until the first ``accept``.

        Once a command has been accepted the reference is that command (where the pusher is headed),
        as in the simulator; call ``reset`` first to re-anchor on a measurement (e.g. a new scene).
        Returns False for anything that is not 3 finite numbers: the measurement is then dropped
        (not kept from before), because a command must never be measured from an unknown position.
        """
        p = _as_vector(position, 3)
        self._measured = p
        return p is not None

    def accept(self, position) -> None:
        """Make ``position`` (3,) the reference for the next command (call it after publishing).

        Raises ``ValueError`` for anything but 3 finite numbers: accepting such a thing is a bug.
        """
        p = _as_vector(position, 3)
        if p is None:
            raise ValueError(f'accept() needs 3 finite numbers, got {position!r}')
        self._accepted = p

    def reset(self, clear_counts: bool = False) -> None:
        """Forget the reference (new scene or re-homed pusher); optionally zero the counters."""
        self._accepted = None
        self._measured = None
        self.speed.reset()
        if clear_counts:
            self.counter = EnvelopeCounter()
            self.held, self.held_seconds = 0, 0.0

    # ------------------------------------------------------------------ checks
    def check(self, position, now_s, observation_stamp_s, frame_id='world') -> str | None:
        """Return ``None`` if ``position`` may be commanded now, else the reason (one of ENVELOPE_REASONS).

        Never raises: malformed input yields a reason. The first failing check wins, in this order:
        position not 3 finite numbers (NON_FINITE), ``frame_id`` (WRONG_FRAME), times not finite
        (NON_FINITE), no observation (NO_OBSERVATION), observation age (STALE_OBSERVATION /
        FUTURE_OBSERVATION), no reference (NO_REFERENCE), then the simulator's geometric checks
        (OUTSIDE_WORKSPACE, OFF_PUSH_HEIGHT, TOO_FAR), then the speed limits (TOO_FAST, TOO_FREQUENT).
        The outcome is counted; the reference is not changed (see ``accept``/``admit``).

        Args:
            position: (3,) commanded pusher center (x, y, z), meters, world frame.
            now_s: current time in seconds (same clock as the observation stamps).
            observation_stamp_s: stamp (seconds) of the observation the command was computed from,
                or ``None`` if there was none.
            frame_id: frame the command is expressed in; must equal ``config.frame_id`` exactly.
        """
        reason = self._reason(position, now_s, observation_stamp_s, frame_id)
        self.counter.record(reason)
        return reason

    def admit(self, position, now_s, observation_stamp_s, frame_id='world') -> str | None:
        """``check`` and, if it passes, ``accept``: the single call in front of a publisher. A command
        that passes everything but the speed limits is held (slept on, counted in ``held``) until it
        may go; the wait is at most one step's time at ``max_speed``."""
        reason = self._reason(position, now_s, observation_stamp_s, frame_id)
        if reason in SPEED_REASONS:   # everything else passed: wait, then judge again (age grew meanwhile)
            wait = self.speed.wait_s(position, self._clock())
            self._sleep(wait)
            self.held += 1
            self.held_seconds += wait
            reason = self._reason(position, float(now_s) + wait, observation_stamp_s, frame_id)
        self.counter.record(reason)
        if reason is None:
            self.accept(position)
            self.speed.accept(position, self._clock())
        return reason

    def _reason(self, position, now_s, observation_stamp_s, frame_id) -> str | None:
        p = _as_vector(position, 3)
        if p is None:
            return NON_FINITE
        if not isinstance(frame_id, str) or frame_id != self.config.frame_id:
            return WRONG_FRAME
        if not _is_finite_number(now_s):
            return NON_FINITE
        if observation_stamp_s is None:
            return NO_OBSERVATION
        if not _is_finite_number(observation_stamp_s):
            return NON_FINITE
        age = float(now_s) - float(observation_stamp_s)
        if age > self.config.max_observation_age_s:
            return STALE_OBSERVATION
        if age < -self.config.max_clock_skew_s:
            return FUTURE_OBSERVATION
        ref = self.reference
        if ref is None:
            return NO_REFERENCE
        reason = validate_command(p, ref, self._limits)
        if reason is None and self.config.limit_speed:
            reason = self.speed.check(p, self._clock())
        return reason

    # ------------------------------------------------------------------ command shaping
    def clamp_step(self, target_xy) -> np.ndarray:
        """Turn a desired waypoint into a command the envelope accepts (geometrically).

        Args:
            target_xy: (2,) desired pusher position (x, y) in meters; a (3,) input's z is ignored.
        Returns:
            (3,) the point at most ``max_step`` from the reference along the line to the target
            (the target clipped into the shrunk workspace first), at the push height. If the
            reference itself lies inside the shrunk workspace the result always passes the geometric
            checks; if it lies outside, the result steps toward the workspace and may still be
            rejected (OUTSIDE_WORKSPACE), which is the point: the envelope never widens itself.
        Raises:
            ValueError: no reference yet, or ``target_xy`` is not 2 (or 3) finite numbers. The
            command must still go through ``check`` (which also covers time and frame).
        """
        ref = self.reference
        if ref is None:
            raise ValueError('clamp_step: no reference yet (call set_reference or accept first)')
        t = _as_vector(target_xy, 2)
        if t is None:
            t = _as_vector(target_xy, 3)
        if t is None:
            raise ValueError(f'clamp_step: target must be 2 finite numbers (x, y), got {target_xy!r}')
        goal = np.clip(t[:2], self._lo, self._hi)
        delta = goal - ref[:2]
        dist = math.hypot(delta[0], delta[1])
        xy = goal if dist <= self.config.max_step else ref[:2] + delta * (self.config.max_step / dist)
        # Clipping again only undoes float rounding at the border: projecting onto the box never moves
        # a point farther from a reference that is inside it.
        if np.all(ref[:2] >= self._lo) and np.all(ref[:2] <= self._hi):
            xy = np.clip(xy, self._lo, self._hi)
        return np.array([xy[0], xy[1], self.config.push_height], dtype=np.float64)

    def summary(self) -> dict[str, int]:
        """Counts for /diagnostics: 'accepted', 'rejected' (total), one entry per ENVELOPE_REASONS and
        'held_for_speed' (commands the speed limits delayed, not rejected)."""
        return {**self.counter.summary(), 'held_for_speed': self.held}


def _as_vector(value, n: int) -> np.ndarray | None:
    """``value`` as a finite float64 (n,) array (a copy), or ``None`` if it is not exactly that."""
    try:
        v = np.array(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        return None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        return None
    return v
