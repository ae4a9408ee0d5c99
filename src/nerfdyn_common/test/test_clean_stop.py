"""stops_cleanly and write_text_atomic in-process (the commands themselves: tests/test_clean_shutdown.py)."""

from __future__ import annotations

import gc
import signal
import sys
import time
import weakref

import pytest

from nerfdyn_common.clean_stop import StopSignals, stops_cleanly, write_text_atomic


@pytest.fixture
def keep_handlers():
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, handler in previous.items():
        signal.signal(s, handler)


def test_a_stop_signal_ends_the_command_with_0_and_one_line(keep_handlers, capsys):
    cleaned = []

    @stops_cleanly('toy')
    def main(argv=None) -> int:
        try:
            signal.raise_signal(signal.SIGTERM)
        except KeyboardInterrupt:
            signal.raise_signal(signal.SIGINT)   # a second Ctrl-C during the clean-up: ignored
            cleaned.append(True)
            raise
        return 1

    assert main([]) == 0
    assert cleaned == [True]
    assert capsys.readouterr().err == 'toy: stopped (SIGTERM)\n'
    # the process is ending: a late signal must not kill it with -2 during the teardown
    assert signal.getsignal(signal.SIGINT) == signal.getsignal(signal.SIGTERM) == signal.SIG_IGN


def test_a_run_without_a_stop_keeps_its_exit_code_and_the_handlers(keep_handlers, capsys):
    before = signal.getsignal(signal.SIGINT)

    @stops_cleanly('toy')
    def main(argv=None) -> int:
        assert signal.getsignal(signal.SIGINT) is not before   # ours while it runs
        return 3

    assert main([]) == 3
    assert signal.getsignal(signal.SIGINT) is before
    assert capsys.readouterr().err == ''


def test_write_text_atomic_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / 'report.json'
    path.write_text('old')
    assert write_text_atomic(path, 'new') == path
    assert path.read_text() == 'new'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['report.json']


def test_a_command_run_by_another_passes_the_stop_on(keep_handlers, capsys):
    """A benchmark calling a training command's main: both stop (the outer one must not carry on, deaf to
    Ctrl-C), the inner one after its clean-up, and the outer one says it stopped."""
    steps = []

    @stops_cleanly('inner')
    def inner(argv=None) -> int:
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            steps.append('inner saved')
            raise
        return 1

    @stops_cleanly('outer')
    def outer(argv=None) -> int:
        inner([])
        steps.append('outer carried on')
        return 1

    assert outer([]) == 0
    assert steps == ['inner saved']
    assert capsys.readouterr().err == 'outer: stopped (SIGINT)\n'
    assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN


class SignalledWhileCollected:
    """An object whose finalizer receives a stop signal (the garbage collector runs finalizers anywhere)."""

    def __del__(self) -> None:
        signal.raise_signal(signal.SIGINT)
        sum(range(1000))   # the handler runs here, inside the finalizer


def signalled(_ref: object) -> None:
    signal.raise_signal(signal.SIGINT)
    sum(range(1000))


class Watched:
    """A plain object to watch with a weak reference."""


@pytest.mark.parametrize('mode', ['reference drop', 'garbage collector', 'weakref callback'])
def test_a_stop_signal_inside_a_finalizer_still_stops_the_command_without_a_traceback(keep_handlers, capfd, mode):
    ran_on, kept = [], []

    @stops_cleanly('toy')
    def main(argv=None) -> int:
        if mode == 'reference drop':
            SignalledWhileCollected()
        elif mode == 'weakref callback':
            watched = Watched()
            kept.append(weakref.ref(watched, signalled))   # a weak reference calls back only while it lives
            del watched
        else:
            cycle = SignalledWhileCollected()
            cycle.me = cycle
            del cycle
            gc.collect()
        work_until = time.monotonic() + 5.0   # the rest of the command's work
        while time.monotonic() < work_until:
            sum(range(1000))
        ran_on.append(True)   # the stop was lost: the command went on
        return 1

    assert main([]) == 0
    assert ran_on == []
    err = capfd.readouterr().err
    assert err == 'toy: stopped (SIGINT)\n', err


def test_other_unraisable_reports_still_reach_the_previous_hook(keep_handlers, monkeypatch):
    seen = []
    monkeypatch.setattr(sys, 'unraisablehook', lambda unraisable: seen.append(unraisable.exc_type))

    class FailsWhileCollected:
        def __del__(self) -> None:
            raise ValueError('a real bug in a finalizer')

    with StopSignals():
        FailsWhileCollected()
    assert seen == [ValueError]
    assert sys.unraisablehook is not None and sys.unraisablehook.__name__ == '<lambda>'
