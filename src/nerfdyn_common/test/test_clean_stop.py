"""stops_cleanly and write_text_atomic in-process (the commands themselves: tests/test_clean_shutdown.py)."""

from __future__ import annotations

import signal

import pytest

from nerfdyn_common.clean_stop import stops_cleanly, write_text_atomic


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
