"""Run nerfdyn executables as real processes (the demo, the integration tests and the pip launcher use this).

An isolated ``RosGraph`` (the default) gets its own ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a
``ROS_HOME`` in a temp dir; every process runs in its own process group and is stopped with SIGINT
to that group (SIGKILL only if it ignores SIGINT).

``start_in_group`` and ``stop_groups`` are the one implementation of that: ``Proc.stop`` uses them with a single
signal, ``nerfdyn_bringup``'s launcher with SIGINT, then SIGTERM, then SIGKILL for many processes at once.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ament_index_python.packages import get_package_prefix

_used_domains: set[int] = set()


def executable(package: str, name: str) -> str:
    """Path of ``ros2 run <package> <name>``'s executable."""
    path = Path(get_package_prefix(package)) / 'lib' / package / name
    if not path.is_file():
        raise FileNotFoundError(f'{path} missing: run `make build`')
    return str(path)


def unique_domain_id() -> int:
    """A domain id unused by this test process (1..101; pid-salted to separate parallel runs)."""
    base = os.getpid() % 97
    for k in range(101):
        d = 1 + (base + k) % 101
        if d not in _used_domains:
            _used_domains.add(d)
            return d
    raise RuntimeError('no free ROS_DOMAIN_ID left')


# What ``ros2 launch`` does on shutdown: SIGINT, SIGTERM after 5 s, SIGKILL after 5 s more.
DEFAULT_ESCALATION: tuple[tuple[int, float], ...] = ((signal.SIGINT, 5.0), (signal.SIGTERM, 5.0))


def start_in_group(cmd: Sequence[str], *, env: dict[str, str] | None = None, cwd: str | Path | None = None,
                   stdin=None, stdout=None, stderr=None) -> subprocess.Popen:
    """``Popen`` in a new session, so the child leads its own process group.

    A terminal's Ctrl-C then reaches only the parent (which decides how to stop the children), and one
    ``killpg`` reaches the child and everything it spawned. SIGINT and SIGTERM get their default action
    back in the child: a parent started in the background (``cmd &``, nohup) ignores SIGINT, the child
    would inherit that, and a shell cannot trap a signal it inherited as ignored — we stop children with
    SIGINT.
    """
    return subprocess.Popen(list(cmd), env=env, cwd=cwd, stdin=stdin, stdout=stdout, stderr=stderr,
                            start_new_session=True, preexec_fn=_default_stop_signals)


def _default_stop_signals() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def signal_group(popen: subprocess.Popen, sig: int) -> bool:
    """Send ``sig`` to ``popen``'s process group if the process still runs; True if sent."""
    if popen.poll() is not None:
        return False
    try:
        os.killpg(popen.pid, sig)
    except ProcessLookupError:   # exited between poll() and killpg()
        return False
    return True


def _live_group_members(pgid: int) -> list[int] | None:
    """Pids of the live (not zombie) processes in group ``pgid``; None without /proc."""
    try:
        entries = os.listdir('/proc')
    except OSError:
        return None
    members = []
    for entry in entries:
        if not entry.isdigit():
            continue
        try:
            stat = Path(f'/proc/{entry}/stat').read_text()
        except OSError:   # exited meanwhile
            continue
        fields = stat.rsplit(')', 1)[1].split()   # after "(comm)": state, ppid, pgrp, ...
        if int(fields[2]) == pgid and fields[0] not in 'ZX':
            members.append(int(entry))
    return members


# A nerfdyn node writes every thread's Python stack to its stderr on this signal (node_runner registers it):
# a process about to be SIGKILLed for ignoring the stop signals gets it first, so its log says where it hung.
STACK_DUMP_SIGNAL = signal.SIGUSR1


def catches_signal(pid: int, sig: int) -> bool:
    """Whether process ``pid`` has a handler installed for ``sig`` (its /proc SigCgt mask); False if unknown."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('SigCgt:'):
                return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    except (OSError, ValueError, IndexError):
        pass
    return False


def dump_stacks(popen: subprocess.Popen) -> bool:
    """Ask a still-running ``popen`` that catches ``STACK_DUMP_SIGNAL`` for its stacks; True if asked.

    Only a process with a handler is sent the signal (its default action would kill it); the caller
    gives it a moment to write the dump before whatever comes next.
    """
    if popen.poll() is not None or not catches_signal(popen.pid, STACK_DUMP_SIGNAL):
        return False
    try:
        os.kill(popen.pid, STACK_DUMP_SIGNAL)
    except ProcessLookupError:
        return False
    return True


def kill_group_leftovers(popen: subprocess.Popen, grace: float = 0.2) -> bool:
    """SIGKILL whatever is left alive in the group of an exited ``popen`` (helpers it spawned); True if any was.

    Members get ``grace`` seconds first: they usually got the same signal as the leader and are exiting.
    Zombies don't count (they are gone, only not yet reaped by init).
    """
    if popen.poll() is None:
        return False
    pgid = popen.pid   # the group id outlives its reaped leader while members remain
    deadline = time.monotonic() + grace
    members = _live_group_members(pgid)
    while members and time.monotonic() < deadline:
        time.sleep(0.01)
        members = _live_group_members(pgid)
    if members == []:
        return False
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        return False
    return True


@dataclass
class StopOutcome:
    """How one process ended under ``stop_groups``."""

    returncode: int | None                          # None: still running after SIGKILL's wait
    signals: list[int] = field(default_factory=list)  # the signals sent to its group, in order
    leftovers_killed: bool = False                  # members of its group outlived it and were SIGKILLed
    stacks_dumped: bool = False                     # it was asked for its stacks (STACK_DUMP_SIGNAL) before SIGKILL

    @property
    def killed(self) -> bool:
        return signal.SIGKILL in self.signals


def stop_groups(popens: Sequence[subprocess.Popen],
                escalation: Sequence[tuple[int, float]] = DEFAULT_ESCALATION, *,
                kill_wait: float = 5.0, kill_leftovers: bool = False, hurry: threading.Event | None = None,
                on_escalate=None, poll_s: float = 0.02) -> list[StopOutcome]:
    """Stop several process groups together: each ``(signal, timeout)`` step goes to every group still
    running, then waits up to ``timeout`` for all of them; whatever survives every step gets SIGKILL (a
    nerfdyn node is first asked for its threads' stacks, ``dump_stacks``, which land in its log).

    All groups share each step's wait, so stopping N processes takes one timeout, not N. ``hurry`` (set by a
    second Ctrl-C, say) cuts the current wait short and is cleared. ``on_escalate(sig, popens)`` is called
    before each step after the first with the processes that are still running. ``kill_leftovers``: once a
    process it stopped has exited, SIGKILL any members of its group it left behind.
    """
    outcomes = [StopOutcome(p.poll()) for p in popens]
    pending = [i for i, p in enumerate(popens) if p.poll() is None]

    def still_running(i: int) -> bool:
        if popens[i].poll() is None:
            return True
        # Right after the reap: the group id cannot have been reused yet.
        if kill_leftovers:
            outcomes[i].leftovers_killed = kill_group_leftovers(popens[i])
        return False

    steps = [*escalation, (signal.SIGKILL, kill_wait)]
    for k, (sig, timeout) in enumerate(steps):
        if not pending:
            break
        if k > 0 and on_escalate is not None:
            on_escalate(sig, [popens[i] for i in pending])
        if sig == signal.SIGKILL:
            for i in pending:
                outcomes[i].stacks_dumped = dump_stacks(popens[i])
            if any(outcomes[i].stacks_dumped for i in pending):
                time.sleep(0.5)                    # let them write where they hang before they die
        for i in pending:
            if signal_group(popens[i], sig):
                outcomes[i].signals.append(sig)
        deadline = time.monotonic() + timeout
        while pending and time.monotonic() < deadline:
            pending = [i for i in pending if still_running(i)]
            if hurry is not None and hurry.is_set():
                hurry.clear()
                break
            if pending:
                time.sleep(poll_s)
        pending = [i for i in pending if still_running(i)]
    for i, p in enumerate(popens):
        outcomes[i].returncode = p.poll()
    return outcomes


class Proc:
    def __init__(self, popen: subprocess.Popen, log_path: Path, name: str):
        self.popen, self.log_path, self.name = popen, log_path, name

    @property
    def pid(self) -> int:
        return self.popen.pid

    def log(self) -> str:
        return self.log_path.read_text(errors='replace') if self.log_path.exists() else ''

    def running(self) -> bool:
        return self.popen.poll() is None

    def send_signal(self, sig: int) -> None:
        signal_group(self.popen, sig)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Send ``sig`` to the process group and wait; SIGKILL after ``timeout``. Returns the exit code."""
        outcome = stop_groups([self.popen], [(sig, timeout)], kill_wait=5.0)[0]
        if outcome.killed:
            raise TimeoutError(f'{self.name} ignored signal {sig}; log:\n{self.log()}')
        return outcome.returncode


class RosGraph:
    """An isolated graph: ``env`` for child processes, and ``os.environ`` patched for this process too
    (call ``apply_to_this_process`` before ``rclpy.init`` to join the graph from the test)."""

    def __init__(self, tmp_path: Path, isolated: bool = True):
        self.tmp = Path(tmp_path)
        self.tmp.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ)
        self.env.update({'PYTHONUNBUFFERED': '1', 'RCUTILS_LOGGING_BUFFERED_STREAM': '0'})
        if isolated:
            self.domain_id = unique_domain_id()
            self.ros_home = self.tmp / 'ros_home'
            self.ros_home.mkdir(parents=True, exist_ok=True)
            self.env.update({
                'ROS_DOMAIN_ID': str(self.domain_id),
                'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                'ROS_HOME': str(self.ros_home),
            })
        else:   # join the user's graph (their ROS_DOMAIN_ID and ROS_HOME)
            self.domain_id = int(self.env.get('ROS_DOMAIN_ID', '0'))
            self.ros_home = Path(self.env.get('ROS_HOME') or Path.home() / '.ros')
        self.procs: list[Proc] = []

    def apply_to_this_process(self) -> None:
        for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_HOME'):
            if key in self.env:
                os.environ[key] = self.env[key]

    def start(self, package: str, exe: str, *args: str, name: str | None = None) -> Proc:
        name = name or exe
        log_path = self.tmp / f'{name}.{len(self.procs)}.log'
        log = open(log_path, 'wb')  # noqa: SIM115 - closed by the OS with the child
        popen = start_in_group([executable(package, exe), *args], env=self.env, stdout=log,
                               stderr=subprocess.STDOUT, cwd=self.tmp)
        proc = Proc(popen, log_path, name)
        self.procs.append(proc)
        return proc

    def wait_for_log(self, proc: Proc, text: str, timeout: float = 20.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if text in proc.log():
                return
            if not proc.running():
                break
            time.sleep(0.05)
        raise TimeoutError(f'{proc.name} did not log {text!r} within {timeout} s; log:\n{proc.log()}')

    def stop_all(self) -> None:
        for p in reversed(self.procs):
            if p.running():
                with contextlib.suppress(TimeoutError):
                    p.stop()

