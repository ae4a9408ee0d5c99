"""Stopping on SIGINT / SIGTERM without a traceback or a half-written file.

``StopSignals`` and ``ignore_stop_signals`` serve the nodes (``node_runner``) and the batch commands (datagen,
train_autoencoder, train_dynamics, evaluate, plan_benchmark, bag_info, hsv_tool, the benchmark scripts) alike;
this module needs no rclpy.

``stops_cleanly(prog)`` wraps a command's ``main(argv) -> int``: the first SIGINT or SIGTERM (Ctrl-C sends SIGINT to
the terminal's whole process group) raises ``KeyboardInterrupt`` once, every later one is ignored, so the command's
own clean-up (write the checkpoint, the partial report) runs to its end however often the user presses Ctrl-C. The
wrapper then prints one line ``<prog>: stopped (SIGINT)`` and returns 0, as a node does. A command that keeps what
it has done catches the ``KeyboardInterrupt`` where it can, saves, says what it kept and where, and raises it again.

A command run from another one (a benchmark calling ``train_autoencoder``'s ``main``) passes the stop on to it after
its own clean-up, so the outer one stops too instead of carrying on. After a stop both signals stay ignored: the
process is ending, and Python's teardown would otherwise restore the default action and a late Ctrl-C would kill
it with -2 (see ``node_runner``). A run that ends without a stop gets the previous handlers back.

A signal can arrive while a finalizer (an object's ``__del__``, run by the garbage collector anywhere) executes;
Python cannot raise out of a finalizer, so it would print the ``KeyboardInterrupt`` as "Exception ignored in ..."
with a traceback and drop it, and the command would run on with its stop spent. While ``StopSignals`` is active
that report is silenced and the stop is delivered again as soon as the finalizer has returned.
"""

from __future__ import annotations

import _thread
import functools
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def ignore_stop_signals() -> None:
    """SIGINT and SIGTERM ignored from now on, through the interpreter's teardown (main thread only).

    For a process that has finished its clean-up: Python resets the handlers it installed to the default
    action while it tears down (threads, modules, DDS), where a late second Ctrl-C would kill it with -2.
    """
    for s in STOP_SIGNALS:
        signal.signal(s, signal.SIG_IGN)


class StopSignals:
    """SIGINT and SIGTERM while active: the first raises ``KeyboardInterrupt``, every later one is ignored.

    A context manager for the main thread (elsewhere Python cannot set handlers and it does nothing); on exit
    the previous handlers come back, or with ``restore=False`` both signals stay ignored (SIG_IGN, which the
    interpreter's teardown keeps). Set ``stopping`` to ignore signals from then on without the
    ``KeyboardInterrupt`` (the clean-up has begun). ``received`` lists the signals seen, in order.
    A ``KeyboardInterrupt`` that a finalizer swallowed is raised again once the finalizer has returned.
    """

    def __init__(self, restore: bool = True) -> None:
        self.restore = restore
        self.stopping = False
        self.received: list[int] = []
        self._previous: dict[int, Any] = {}
        self._previous_hook: Callable[[Any], None] | None = None
        self._redelivering = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        if self._redelivering:   # a stop put off while a finalizer ran, now due: not a new signal
            self._redelivering = False
        else:
            self.received.append(signum)
        if self.stopping:
            return
        if in_finalizer(frame):
            # Python cannot raise out of a finalizer: it would report the KeyboardInterrupt as a traceback and
            # drop it, and the command would run on with its stop spent
            self._put_off(signum)
            return
        self.stopping = True
        raise KeyboardInterrupt

    def _put_off(self, signum: int) -> None:
        """Call this handler again with ``signum`` once the main thread is out of every finalizer."""
        self._redelivering = True
        main = threading.main_thread().ident

        def deliver() -> None:
            while in_finalizer(sys._current_frames().get(main)):
                time.sleep(0.001)
            _thread.interrupt_main(signum)

        threading.Thread(target=deliver, name='stop-signal-redelivery', daemon=True).start()

    def _unraisable(self, unraisable: Any) -> None:
        """``sys.unraisablehook`` while active: our ``KeyboardInterrupt``, lost in a finalizer that
        ``in_finalizer`` does not see (a weakref callback), is raised again once the hook has returned."""
        if unraisable.exc_type is KeyboardInterrupt and self.stopping and self.received:
            self.stopping = False
            self._put_off(self.received[-1])
            return
        (self._previous_hook or sys.__unraisablehook__)(unraisable)

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self) for s in STOP_SIGNALS}
            self._previous_hook, sys.unraisablehook = sys.unraisablehook, self._unraisable
        return self

    def __exit__(self, *_exc: object) -> None:
        if self._previous_hook is not None and sys.unraisablehook == self._unraisable:
            sys.unraisablehook = self._previous_hook
        if self._previous and not self.restore:
            ignore_stop_signals()
        elif self.restore:
            for s, handler in self._previous.items():
                signal.signal(s, handler)
        self._previous = {}


def in_finalizer(frame: FrameType | None) -> bool:
    """Whether ``frame`` runs inside a finalizer (an object's ``__del__``) or an unraisable-exception hook."""
    while frame is not None:
        if frame.f_code.co_name == '__del__' or frame.f_code is StopSignals._unraisable.__code__:
            return True
        frame = frame.f_back
    return False


Main = Callable[[list[str] | None], int]


def stops_cleanly(prog: str) -> Callable[[Main], Main]:
    """Decorator for a batch command's ``main``: a stop signal ends it with exit code 0 and no traceback."""
    def wrap(main: Main) -> Main:
        @functools.wraps(main)
        def run(argv: list[str] | None = None) -> int:
            main_thread = threading.current_thread() is threading.main_thread()
            # called from another such command (a benchmark running train_autoencoder's main): that one ends the
            # process, so the stop goes on to it, with its signals already counted
            outer = signal.getsignal(signal.SIGINT) if main_thread else None
            outer = outer if isinstance(outer, StopSignals) else None
            stop = StopSignals()
            try:
                with stop:
                    return main(argv)
            except KeyboardInterrupt:
                if outer is not None:
                    outer.stopping = True
                    outer.received += stop.received
                    raise
                name = signal.Signals(stop.received[0]).name if stop.received else 'KeyboardInterrupt'
                print(f'{prog}: stopped ({name})', file=sys.stderr, flush=True)
                return 0
            finally:
                if stop.received and outer is None and main_thread:
                    ignore_stop_signals()
        return run
    return wrap



def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename: a reader, or a run stopped halfway,
    never leaves a half-written file (the old one stays until the new one is complete)."""
    path = Path(path)
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(text)
    os.replace(tmp, path)
    return path
