"""``nerfdyn_common.processes``' group spawning and stopping, which the launcher and the graph tests share."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from nerfdyn_common.processes import STACK_DUMP_SIGNAL, Proc, catches_signal, start_in_group, stop_groups

POLITE = 'trap "exit 0" INT; while :; do sleep 0.05; done'      # exits 0 on SIGINT
DEAF = 'trap "" INT; while :; do sleep 0.05; done'              # SIGINT ignored, SIGTERM kills


def sh(script: str, tmp_path, name: str = 'p') -> Proc:
    log = tmp_path / f'{name}.log'
    popen = start_in_group(['sh', '-c', script], stdout=open(log, 'wb'), stderr=subprocess.STDOUT)  # noqa: SIM115
    time.sleep(0.1)   # let the trap be installed
    return Proc(popen, log, name)


def test_proc_stop_returns_the_exit_code_and_its_group_is_gone(tmp_path):
    p = sh(POLITE, tmp_path)
    assert p.stop() == 0 and not p.running()
    with pytest.raises(ProcessLookupError):
        os.killpg(p.pid, 0)
    assert p.stop() == 0   # stopping an exited process just reports its code


def test_proc_stop_kills_and_raises_when_the_signal_is_ignored(tmp_path):
    p = sh(DEAF, tmp_path)
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match='ignored signal'):
        p.stop(timeout=0.3)
    assert not p.running() and p.popen.returncode == -signal.SIGKILL
    assert time.monotonic() - t0 < 3


def test_stop_groups_shares_each_wait_and_escalates(tmp_path):
    procs = [sh(DEAF, tmp_path, f'deaf{i}') for i in range(3)] + [sh(POLITE, tmp_path, 'polite')]
    seen = []
    t0 = time.monotonic()
    outcomes = stop_groups([p.popen for p in procs], [(signal.SIGINT, 0.5), (signal.SIGTERM, 2.0)],
                           on_escalate=lambda sig, popens: seen.append((sig, len(popens))))
    elapsed = time.monotonic() - t0
    assert elapsed < 1.5, elapsed   # one SIGINT wait for all four, not one each
    assert [o.returncode for o in outcomes] == [-signal.SIGTERM] * 3 + [0]
    assert outcomes[0].signals == [signal.SIGINT, signal.SIGTERM] and outcomes[3].signals == [signal.SIGINT]
    assert not any(o.killed for o in outcomes)
    assert seen == [(signal.SIGTERM, 3)]


def test_stop_groups_hurry_cuts_the_wait_short(tmp_path):
    p = sh(DEAF, tmp_path)
    hurry = threading.Event()
    threading.Timer(0.3, hurry.set).start()
    t0 = time.monotonic()
    [outcome] = stop_groups([p.popen], [(signal.SIGINT, 30.0)], kill_wait=5.0, hurry=hurry)
    assert time.monotonic() - t0 < 3 and outcome.killed and not hurry.is_set()


HUNG_NODE = '''
import signal, sys, time
from nerfdyn_common.node_runner import watch_for_stack_dump_requests
watch_for_stack_dump_requests()
for s in (signal.SIGINT, signal.SIGTERM):
    signal.signal(s, signal.SIG_IGN)
def stuck_in_a_library_call():
    print('ready', flush=True)
    while True:
        time.sleep(0.05)
stuck_in_a_library_call()
'''


def test_a_node_killed_for_ignoring_the_stop_signals_leaves_its_stacks_in_its_log(tmp_path):
    """A process that ignores SIGINT and SIGTERM but registered the stack dump: before the SIGKILL it is
    asked for its stacks, and its log names the function it hung in. A shell, which has no handler for
    the dump signal, is not sent it (its default action would kill it)."""
    log = tmp_path / 'hung.log'
    popen = start_in_group([sys.executable, '-c', HUNG_NODE], stdout=open(log, 'wb'),  # noqa: SIM115
                           stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 30
    while 'ready' not in log.read_text() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert catches_signal(popen.pid, STACK_DUMP_SIGNAL)
    [outcome] = stop_groups([popen], [(signal.SIGINT, 0.3), (signal.SIGTERM, 0.3)], kill_wait=5.0)
    assert outcome.killed and outcome.stacks_dumped
    text = log.read_text()
    assert 'stuck_in_a_library_call' in text and 'Current thread' in text, text
    shell = sh(DEAF, tmp_path, 'shell')
    assert not catches_signal(shell.pid, STACK_DUMP_SIGNAL)
    [outcome] = stop_groups([shell.popen], [(signal.SIGINT, 0.2)], kill_wait=5.0)
    assert outcome.killed and not outcome.stacks_dumped
