"""run_node and GuardedPublisher on a toy node: exit codes, no traceback, nothing published after shutdown.

The signal tests run the toy as a real process in its own process group (as ros2 launch and nerfdyn's
launcher start nodes) in an isolated graph: own ROS_DOMAIN_ID, localhost discovery.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.exceptions import InvalidHandle
from std_msgs.msg import String

from nerfdyn_common.clean_stop import StopSignals
from nerfdyn_common.node_runner import GuardedPublisher, guarded_publisher, run_node

# Domain ids out of the range the graph tests take (nerfdyn_common.processes.unique_domain_id: 1..101).
DOMAIN = 215

TOY = '''
import os, sys, threading, time
from rclpy.node import Node
from std_msgs.msg import String
from nerfdyn_common.node_runner import StartupError, guarded_publisher, run_node

MODE = os.environ['TOY_MODE']


class Toy(Node):
    def __init__(self):
        super().__init__('toy')
        if MODE == 'startup_error':
            raise StartupError('parameter x: not a good x')
        self.pub = guarded_publisher(self, String, '/toy', 10)
        self.create_timer(0.005, self._busy)
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._work)   # publishes from another thread, as planner_node does
        self._worker.start()
        self._ready = self.create_timer(0.0, self._say_ready)

    def _say_ready(self):   # spinning (a signal now finds the node built and assigned)
        self.destroy_timer(self._ready)
        print('ready', flush=True)

    def _busy(self):
        end = time.monotonic() + 0.02
        try:
            while time.monotonic() < end:   # Python work in the callback: a signal lands in the middle of it
                pass
        except KeyboardInterrupt:
            if MODE == 'converted_interrupt':   # what pybind11 makes of it inside an rclpy call (take_message)
                raise RuntimeError('Unable to convert call argument 0 to Python object') from None
            raise
        self.pub.publish(String(data='timer'))

    def _work(self):
        while not self._stop.is_set():
            self.pub.publish(String(data='worker'))
            time.sleep(0.001)

    def destroy_node(self):
        print('destroying', flush=True)
        self._stop.set()
        if MODE == 'slow_destroy':
            time.sleep(1.0)            # a worker join long enough for a second signal to arrive in it
        self._worker.join()
        super().destroy_node()
        print('destroyed', flush=True)


sys.exit(run_node(Toy, prog='toy', description='a toy node', parameters={'x': (1, 'a number')}))
'''


@pytest.fixture(scope='module')
def toy(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp('toy') / 'toy.py'
    path.write_text(TOY)
    return path


class Toy:
    """The toy as a process in its own group; its stdout and stderr in files (read while it runs)."""

    def __init__(self, script: Path, mode: str, domain: int) -> None:
        self.out, self.err = script.with_suffix(f'.{mode}.{domain}.out'), script.with_suffix(f'.{mode}.{domain}.err')
        env = {**os.environ, 'TOY_MODE': mode, 'ROS_DOMAIN_ID': str(domain),
               'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'}
        with open(self.out, 'wb') as out, open(self.err, 'wb') as err:
            self.proc = subprocess.Popen([sys.executable, str(script)], env=env, stdout=out, stderr=err,
                                         start_new_session=True)

    def wait_for(self, text: str, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end and self.proc.poll() is None:
            if text in self.out.read_text():
                return
            time.sleep(0.01)
        if text not in self.out.read_text():
            self.finish()
            raise AssertionError(f'no {text!r} from the toy (exit code {self.proc.poll()}): {self.err.read_text()}')

    def signal(self, sig: int) -> None:
        os.killpg(self.proc.pid, sig)

    def finish(self, timeout: float = 30.0) -> tuple[int, str, str]:
        """Exit code, stdout, stderr; a toy still running after ``timeout`` is SIGKILLed (and fails)."""
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
            raise AssertionError(f'the toy did not exit within {timeout} s; stderr: {self.err.read_text()}') from None
        return code, self.out.read_text(), self.err.read_text()


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_at_random_moments_is_a_clean_stop(toy, sig):
    rng = random.Random(sig)
    for k in range(3):
        node = Toy(toy, 'busy', DOMAIN + k)
        node.wait_for('ready')
        time.sleep(rng.uniform(0.0, 0.3))
        node.signal(sig)
        code, out, err = node.finish()
        assert code == 0 and 'Traceback' not in err, (signal.Signals(sig).name, code, err)
        assert 'destroyed' in out, out


def test_a_signal_that_rclpy_turns_into_a_runtime_error_is_a_clean_stop(toy):
    """SIGINT inside an rclpy call surfaces as the call's RuntimeError (seen at a demo's stop: mask_node
    exit 1 with 'Unable to convert call argument' from take_message); after a stop signal that is a stop."""
    for k in range(3):
        node = Toy(toy, 'converted_interrupt', DOMAIN + 6 + k)
        node.wait_for('ready')
        time.sleep(0.1 * k)
        node.signal(signal.SIGINT)
        code, out, err = node.finish()
        assert code == 0 and 'Traceback' not in err, (code, err)
        assert 'destroyed' in out, out


def test_signals_during_the_clean_up_are_ignored(toy):
    node = Toy(toy, 'slow_destroy', DOMAIN + 3)
    node.wait_for('ready')
    node.signal(signal.SIGINT)
    node.wait_for('destroying')
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):   # a terminal's Ctrl-C twice, then launch's SIGTERM
        node.signal(sig)
        time.sleep(0.05)
    node.wait_for('destroyed')
    with contextlib.suppress(ProcessLookupError):   # and while the interpreter tears down
        for _ in range(20):
            node.signal(signal.SIGINT)
            time.sleep(0.005)
    code, out, err = node.finish()
    assert code == 0 and 'Traceback' not in err, (code, err)
    assert 'destroyed' in out, out


def test_a_startup_error_is_exit_2_with_one_line(toy):
    code, _, err = Toy(toy, 'startup_error', DOMAIN + 4).finish()
    assert code == 2 and err.strip() == 'toy: parameter x: not a good x', err


def test_help_lists_the_parameters_and_stray_arguments_are_an_error(capsys):
    with pytest.raises(SystemExit) as exit_:
        run_node(_never_built, prog='toy', description='a toy node', parameters={'x': (1, 'a number')},
                 argv=['toy', '--help'])
    assert exit_.value.code == 0 and 'x (default 1): a number' in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_:
        run_node(_never_built, prog='toy', description='a toy node', argv=['toy', 'stray', '--ros-args', '-p', 'x:=2'])
    assert exit_.value.code == 2 and 'unrecognized arguments: stray' in capsys.readouterr().err


def _never_built():
    raise AssertionError('the node must not be built for --help or a stray argument')


def test_guarded_publisher_is_quiet_only_after_shutdown():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN + 5)
    node = rclpy.create_node('guarded', context=context)
    try:
        pub = guarded_publisher(node, String, '/guarded', 10)
        assert isinstance(pub, GuardedPublisher) and pub.topic_name == '/guarded'
        assert pub.publish(String(data='a')) is True
        raw = node.create_publisher(String, '/raw', 10)
        node.destroy_publisher(raw)
        with pytest.raises(InvalidHandle):   # a destroyed publisher while the context runs is a bug: raised
            GuardedPublisher(node, raw).publish(String(data='b'))
        context.shutdown()
        assert pub.publish(String(data='c')) is False   # rclpy's publish would raise RCLError here
    finally:
        node.destroy_node()
        context.try_shutdown()


def test_stop_signals_raise_once_then_ignore():
    previous = signal.getsignal(signal.SIGINT)
    with StopSignals() as stop:
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGTERM)   # ignored: the stop has begun
        signal.raise_signal(signal.SIGINT)
        assert stop.received == [signal.SIGINT, signal.SIGTERM, signal.SIGINT]
    assert signal.getsignal(signal.SIGINT) is previous


def test_stop_signals_can_leave_the_signals_ignored():
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with StopSignals(restore=False):
            pass
        assert signal.getsignal(signal.SIGINT) == signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


_HALF_BUILT_TASK = r'''
import gc, sys
import rclpy.task
from nerfdyn_common.node_runner import quiet_half_built_futures
if sys.argv[1] == 'quiet':
    quiet_half_built_futures()

class Interrupted(rclpy.task.Task):
    def __init__(self):
        raise KeyboardInterrupt   # a stop signal landing inside Task.__init__, before its attributes exist

try:
    Interrupted()
except KeyboardInterrupt:
    pass
gc.collect()

class Other:
    def __del__(self):
        raise ValueError('any other unraisable error is still reported')

Other()
gc.collect()
'''


@pytest.mark.parametrize('mode', ['quiet', 'plain'])
def test_a_half_built_rclpy_task_is_not_reported_as_a_traceback(mode):
    """rclpy's Future.__del__ on a Task a stop signal interrupted prints "Exception ignored ... Traceback"
    (seen in a launcher log at Ctrl-C); run_node's hook drops exactly that report and keeps every other."""
    out = subprocess.run([sys.executable, '-c', _HALF_BUILT_TASK, mode], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert 'any other unraisable error is still reported' in out.stderr
    assert ('Future.__del__' in out.stderr) == (mode == 'plain'), out.stderr
