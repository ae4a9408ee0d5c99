"""TimeJumpDetector: one event per jump back, leftovers of the old time line, clock jumps, forward gaps."""

from __future__ import annotations

import pytest

from nerfdyn_common.time_jumps import JUMP, LEFTOVER, OK, TimeJumpDetector

S = 1_000_000_000


def test_forward_gaps_and_small_reorderings_are_no_jumps():
    d = TimeJumpDetector(['a', 'b'], tolerance_ns=S)
    assert [d.check('a', t) for t in (10 * S, 10 * S + 5, 100 * S)] == [OK, OK, OK]
    assert d.check('b', 100 * S - S // 2) == OK       # within the tolerance: late, not a jump
    assert d.jumps == 0 and d.newest_ns == 100 * S


def test_a_jump_back_is_one_event_and_the_old_time_line_leftovers_are_flagged():
    d = TimeJumpDetector(['a', 'b', 'c'], tolerance_ns=S)
    for t in (10, 11, 12):
        for s in 'abc':
            assert d.check(s, t * S) == OK
    assert d.check('a', 0) == JUMP and d.jumps == 1
    assert d.last_jump == (12 * S, 0) and 'went back 12.000 s' in d.describe_last()
    assert d.check('b', 12 * S) == LEFTOVER            # in flight from before the jump
    assert d.check('b', 0) == OK                       # b on the new time line: not another jump
    assert d.check('c', S // 10) == OK
    assert d.check('c', 13 * S) == OK                  # c joined the new time line: a forward gap now
    assert d.jumps == 1 and d.leftovers == 1


def test_the_clock_going_back_counts_once_with_the_stamps():
    d = TimeJumpDetector(['a', 'b'], tolerance_ns=S)
    d.check('a', 50 * S)
    assert d.clock_jumped(10 * S) and d.jumps == 1
    assert d.check('a', 10 * S) == OK and d.check('b', 50 * S) == LEFTOVER and d.check('b', 10 * S) == OK
    d2 = TimeJumpDetector(['a'], tolerance_ns=S)
    d2.check('a', 50 * S)
    assert d2.check('a', 10 * S) == JUMP
    assert not d2.clock_jumped(10 * S) and d2.jumps == 1   # the stamps had it already
    assert not TimeJumpDetector(['a'], S).clock_jumped(0)  # nothing seen yet


def test_tolerance_must_be_positive():
    with pytest.raises(ValueError):
        TimeJumpDetector(['a'], 0)
