"""Pusher command validation (the simulator's own safety check)."""

import numpy as np
import pytest

from nerfdyn_common.commands import CommandLimits, RejectionCounter, validate_command

LIMITS = CommandLimits(workspace_min=(-0.2, -0.2), workspace_max=(0.2, 0.2), push_height=0.045, max_step=0.02)
HERE = np.array([0.0, 0.0, 0.045])


@pytest.mark.parametrize('target, expected', [
    ((0.02, 0.0, 0.045), None),                       # exactly one step
    ((0.0141, 0.0141, 0.045), None),                  # diagonal, just under one step
    ((0.0201, 0.0, 0.045), 'step_too_long'),
    ((0.0, 0.0, 0.049), None),                        # inside the height tolerance
    ((0.0, 0.0, 0.051), 'off_push_height'),
    ((np.nan, 0.0, 0.045), 'non_finite'),
    ((0.0, -np.inf, 0.045), 'non_finite'),
    ((0.0, 0.0, np.nan), 'non_finite'),
    ((0.0, 0.0), 'non_finite'),                       # wrong shape
    ((0.2001, 0.0, 0.045), 'outside_workspace'),
])
def test_validate_command(target, expected):
    assert validate_command(target, HERE, LIMITS) == expected


def test_workspace_edge_is_inside():
    edge = np.array([0.2, -0.2, 0.045])
    assert validate_command(edge, edge + [-0.01, 0.01, 0], LIMITS) is None


def test_counter():
    c = RejectionCounter()
    for r in (None, None, 'non_finite', 'step_too_long', 'non_finite'):
        c.record(r)
    assert c.accepted == 2 and c.total_rejected == 3
    assert c.summary()['non_finite'] == 2 and c.summary()['outside_workspace'] == 0
