"""Validation of pusher pose commands: the simulator never executes an unsafe command."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

NON_FINITE = 'non_finite'
OUTSIDE_WORKSPACE = 'outside_workspace'
OFF_PUSH_HEIGHT = 'off_push_height'
TOO_FAR = 'step_too_long'
WRONG_FRAME = 'wrong_frame'
REJECTION_REASONS = (NON_FINITE, OUTSIDE_WORKSPACE, OFF_PUSH_HEIGHT, TOO_FAR, WRONG_FRAME)


@dataclass(frozen=True)
class CommandLimits:
    """The envelope a commanded pusher position must lie in (meters)."""

    workspace_min: tuple[float, float]
    workspace_max: tuple[float, float]
    push_height: float
    max_step: float
    height_tolerance: float = 0.005
    step_tolerance: float = 1e-6  # float slack so that an exact 2 cm step is accepted


def validate_command(position, reference, limits: CommandLimits) -> str | None:
    """Return ``None`` if moving the pusher from ``reference`` to ``position`` is allowed, else why not.

    Args:
        position: (3,) commanded pusher center (x, y, z) in the world frame.
        reference: (3,) the last accepted command (where the pusher is headed).
    """
    p = np.asarray(position, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        return NON_FINITE
    lo, hi = limits.workspace_min, limits.workspace_max
    if not (lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1]):
        return OUTSIDE_WORKSPACE
    if abs(p[2] - limits.push_height) > limits.height_tolerance:
        return OFF_PUSH_HEIGHT
    ref = np.asarray(reference, dtype=np.float64).reshape(-1)
    if math.hypot(p[0] - ref[0], p[1] - ref[1]) > limits.max_step + limits.step_tolerance:
        return TOO_FAR
    return None


class RejectionCounter:
    """Counts rejected commands by reason (for logs and /diagnostics)."""

    def __init__(self) -> None:
        self.accepted = 0
        self.rejected: Counter[str] = Counter()

    def record(self, reason: str | None) -> None:
        if reason is None:
            self.accepted += 1
        else:
            self.rejected[reason] += 1

    @property
    def total_rejected(self) -> int:
        return sum(self.rejected.values())

    def summary(self) -> dict[str, int]:
        return {'accepted': self.accepted, **{r: self.rejected.get(r, 0) for r in REJECTION_REASONS}}
