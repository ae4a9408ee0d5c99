"""Time jumping back: a bag started again or looped, a driver restarted with another clock (pure, no rclpy).

Nodes that keep messages by header stamp (a synchronizer's queues, "newer than the last command" rules)
would otherwise drop everything after such a jump as late. ``TimeJumpDetector`` watches the stamps of
several streams and the node's clock and reports each jump back once:

* a stamp older than the newest stamp seen (any stream) by more than ``tolerance_ns`` is a jump
  (``JUMP``): the caller resets whatever it keeps by stamp;
* the other streams deliver a few messages of the old time line after that (they were in flight): until a
  stream's first stamp on the new time line, its stamps later than the new newest + tolerance are
  leftovers (``LEFTOVER``, to be dropped), and its own step back is not another jump;
* the clock going back (``clock_jumped``) is the same event: it starts the new time line at the clock's
  time, unless the stamps already did (then it is not counted twice).

Forward gaps are not jumps: stamps may move on by any amount.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable

OK, JUMP, LEFTOVER = 'ok', 'jump', 'leftover'


class TimeJumpDetector:
    """One verdict per message (``check``) and per clock jump (``clock_jumped``); ``jumps`` counts events.

    Usage::

        jumps = TimeJumpDetector(['cam0', 'cam1'], tolerance_ns=1_000_000_000)
        verdict = jumps.check('cam0', stamp_ns)   # OK, JUMP (reset your buffers) or LEFTOVER (drop it)
    """

    def __init__(self, streams: Iterable[Hashable], tolerance_ns: int) -> None:
        if int(tolerance_ns) <= 0:
            raise ValueError(f'the time jump tolerance must be > 0 ns, got {tolerance_ns}')
        self.streams = tuple(streams)
        self.tolerance_ns = int(tolerance_ns)
        self.newest_ns: int | None = None
        self.jumps = 0
        self.leftovers = 0
        self.last_jump: tuple[int, int] | None = None   # (newest before, stamp after) of the last jump
        self._pending: set[Hashable] = set()            # streams not yet seen on the new time line

    def check(self, stream: Hashable, stamp_ns: int) -> str:
        """The verdict on one message of ``stream`` stamped ``stamp_ns``."""
        stamp_ns = int(stamp_ns)
        newest, tol = self.newest_ns, self.tolerance_ns
        if stream in self._pending:
            if newest is not None and stamp_ns > newest + tol:
                self.leftovers += 1
                return LEFTOVER
            self._pending.discard(stream)     # its first message on the new time line
        elif newest is not None and stamp_ns < newest - tol:
            self._start_time_line(newest, stamp_ns, exclude=stream)
            return JUMP
        self.newest_ns = stamp_ns if newest is None else max(newest, stamp_ns)
        return OK

    def clock_jumped(self, now_ns: int) -> bool:
        """The clock went back to ``now_ns``: True if that is a new jump (reset), False if the stamps had it."""
        now_ns = int(now_ns)
        if self.newest_ns is None or self.newest_ns <= now_ns + self.tolerance_ns:
            return False
        self._start_time_line(self.newest_ns, now_ns)
        return True

    def _start_time_line(self, old_newest: int, stamp_ns: int, exclude: Hashable | None = None) -> None:
        self.jumps += 1
        self.last_jump = (old_newest, stamp_ns)
        self.newest_ns = stamp_ns
        self._pending = {s for s in self.streams if s != exclude}

    def describe_last(self) -> str:
        """'stamps went back 3.25 s (from 1700000003.250 s to 1700000000.000 s)' for a log line."""
        if self.last_jump is None:
            return 'no time jump'
        before, after = self.last_jump
        return (f'time went back {(before - after) * 1e-9:.3f} s (from {before * 1e-9:.3f} s to '
                f'{after * 1e-9:.3f} s)')
