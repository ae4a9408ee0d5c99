"""Run nerfdyn executables as real processes (the demo and the integration tests use this).

An isolated ``RosGraph`` (the default) gets its own ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a
``ROS_HOME`` in a temp dir; every process runs in its own process group and is stopped with SIGINT
to that group (SIGKILL only if it ignores SIGINT).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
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
        if self.running():
            os.killpg(self.popen.pid, sig)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Send ``sig`` to the process group and wait; SIGKILL after ``timeout``. Returns the exit code."""
        self.send_signal(sig)
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.popen.pid, signal.SIGKILL)
            self.popen.wait(5)
            raise TimeoutError(f'{self.name} ignored signal {sig}; log:\n{self.log()}') from None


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
        popen = subprocess.Popen([executable(package, exe), *args], env=self.env, stdout=log,
                                 stderr=subprocess.STDOUT, start_new_session=True, cwd=self.tmp)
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

