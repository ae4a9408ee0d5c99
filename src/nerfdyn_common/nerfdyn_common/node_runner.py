"""One ``main()`` for every nerfdyn node, with a clean stop; publishers that stay quiet once rclpy stops.

``run_node`` is the whole entry point of a node: ``--help`` (the node's ROS parameters in the epilog) and a
clear error for stray arguments, ``rclpy.init``, the node, ``rclpy.spin`` and the clean-up. It returns

* 0 when the node is stopped — by SIGINT (Ctrl-C, or SIGINT to its process group as ``ros2 launch`` and
  nerfdyn's launcher send it), by SIGTERM, or by a shutdown from elsewhere (``ExternalShutdownException``) —
  during start-up or while spinning, with no traceback. Signals that arrive while the node stops are
  ignored (under ``ros2 launch`` a terminal's Ctrl-C sends SIGINT twice, the terminal's and launch's): the
  clean-up (``destroy_node``; planner_node joins its worker there) is bounded and runs to its end;
* 2 with one line ``<prog>: <reason>`` on stderr when the node cannot start (``StartupError``, an invalid
  parameter value or type, or one of the node's own ``startup_errors``);
* anything else is a bug: it ends with its traceback.

How: rclpy's signal handler shuts the context down and then calls the Python handler that was installed
before ``rclpy.init``. Ours (``StopSignals``) raises ``KeyboardInterrupt`` once, to cut a start-up or a long
callback short, and ignores every later signal — until the process is gone: Python resets its handlers to
the default action while the interpreter tears down (DDS threads, modules), and a late SIGINT there would
kill the node with -2, so ``run_node`` returns with both signals ignored (it is a process's ``main``).
That ``KeyboardInterrupt`` may land inside an rclpy ``Task.__init__``; the half-built Task's ``__del__`` then
fails, which Python reports as a traceback on stderr — ``run_node`` drops exactly that report.

A node that ignores both signals anyway (a library call that never returns) is SIGKILLed by its launcher, which
first sends SIGUSR1: ``run_node`` has every thread's stack written to stderr then, so the log says where it hung.

``GuardedPublisher``: the context goes down (from rclpy's signal handler) while a timer or subscription
callback, or a worker thread, may be about to publish; that publish raises ``RCLError: Failed to publish:
publisher's context is invalid``. A guarded publisher sends nothing once the context is down, and swallows
that error (and ``InvalidHandle``, a publisher already destroyed) only then.
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import io
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import rclpy
from rclpy.clock import ClockChange, JumpHandle, JumpThreshold, TimeJump
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import InvalidHandle, InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.signals import uninstall_signal_handlers
from rclpy.utilities import get_default_context, remove_ros_args

from nerfdyn_common.clean_stop import StopSignals
from nerfdyn_common.processes import STACK_DUMP_SIGNAL

# What rclpy raises when it is used while (or after) its context goes down, or on a destroyed entity.
SHUTDOWN_ERRORS: tuple[type[Exception], ...] = (_rclpy.RCLError, InvalidHandle)


class StartupError(RuntimeError):
    """A configuration problem a node cannot run with (bad parameter, checkpoint, task, table or calibration)."""


STARTUP_ERRORS: tuple[type[Exception], ...] = (StartupError, InvalidParameterValueException,
                                               InvalidParameterTypeException)


def is_shutdown_error(exc: BaseException, context: Context | None = None) -> bool:
    """True for an rclpy error raised because ``context`` (default: the global one) is shut down."""
    return isinstance(exc, SHUTDOWN_ERRORS) and not (context or get_default_context()).ok()


class GuardedPublisher:
    """A publisher that sends nothing, and raises nothing, once its node's context is shut down."""

    def __init__(self, node: Node, publisher: Publisher) -> None:
        self.publisher = publisher
        self._context = node.context

    def publish(self, msg: Any) -> bool:
        """Publish ``msg`` (a message or CDR bytes); False, nothing sent, when the context is shut down."""
        if not self._context.ok():
            return False
        try:
            self.publisher.publish(msg)
        except SHUTDOWN_ERRORS:
            if self._context.ok():   # a real failure, not the shutdown race
                raise
            return False
        return True

    def __getattr__(self, name: str) -> Any:   # topic_name, get_subscription_count, ...
        return getattr(self.publisher, name)


def guarded_publisher(node: Node, msg_type: Any, topic: str, qos: Any, **kwargs: Any) -> GuardedPublisher:
    """``node.create_publisher(...)`` wrapped in a ``GuardedPublisher``."""
    return GuardedPublisher(node, node.create_publisher(msg_type, topic, qos, **kwargs))


def on_clock_jump_back(node: Node, tolerance_ns: int, callback: Callable[[int], None]) -> JumpHandle:
    """Call ``callback(now_ns)`` whenever ``node``'s clock goes back by more than ``tolerance_ns``.

    With ``use_sim_time`` that is /clock going back (a bag replayed with ``--clock`` starting over); the
    switch from system to simulated time is not a jump. Keep the returned handle: the callback lives as long
    as it does. It runs in the thread that moved the clock (the executor's, for /clock).
    """
    def post(jump: TimeJump) -> None:
        if jump.clock_change == ClockChange.ROS_TIME_NO_CHANGE and jump.delta.nanoseconds < -tolerance_ns:
            callback(node.get_clock().now().nanoseconds)

    threshold = JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-int(tolerance_ns)),
                              on_clock_change=False)
    return node.get_clock().create_jump_callback(threshold, post_callback=post)


def parse_node_arguments(prog: str, description: str, parameters: Mapping[str, tuple], argv: Sequence[str]) -> None:
    """``--help`` (listing ``parameters``: name → (default, description, ...)) and an error for stray arguments."""
    params = '\n'.join(f'  {name} (default {spec[0]!r}): {spec[1]}' for name, spec in parameters.items())
    parser = argparse.ArgumentParser(prog=prog, formatter_class=argparse.RawDescriptionHelpFormatter,
                                     description=description,
                                     epilog=f'ROS parameters (set with --ros-args -p name:=value):\n{params}')
    parser.parse_args(remove_ros_args(list(argv))[1:])


def watch_for_stack_dump_requests() -> None:
    """Every thread's Python stack to stderr on ``STACK_DUMP_SIGNAL`` (SIGUSR1), from C, so even a
    main thread stuck inside a library call answers: what a launcher asks before it SIGKILLs a node that
    ignored SIGINT and SIGTERM. Main thread only; elsewhere (or where stderr has no file) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        return
    # no real file behind stderr (a test's capture): no dump
    with contextlib.suppress(AttributeError, ValueError, OSError, io.UnsupportedOperation):
        faulthandler.register(STACK_DUMP_SIGNAL, file=sys.stderr, all_threads=True, chain=False)


def is_half_built_future(unraisable) -> bool:
    """Whether an unraisable exception is rclpy's ``Future.__del__`` failing on a half-built Task.

    A stop signal's ``KeyboardInterrupt`` can land inside ``Task.__init__`` (the executor wrapping a callback)
    before the Future's attributes exist; when that Task is collected its ``__del__`` raises AttributeError,
    which Python prints as "Exception ignored in ..." with a traceback — noise from a clean stop.
    """
    fn = unraisable.object
    return (unraisable.exc_type is AttributeError and getattr(fn, '__qualname__', '') == 'Future.__del__'
            and getattr(fn, '__module__', '') == 'rclpy.task')


def quiet_half_built_futures() -> None:
    """Drop exactly the reports ``is_half_built_future`` names; every other one goes to the previous hook."""
    previous = sys.unraisablehook

    def hook(unraisable) -> None:
        if not is_half_built_future(unraisable):
            previous(unraisable)

    sys.unraisablehook = hook


def run_node(factory: Callable[[], Node], *, prog: str, description: str,
             parameters: Mapping[str, tuple] | None = None, argv: Sequence[str] | None = None,
             startup_errors: tuple[type[Exception], ...] = ()) -> int:
    """Run the node ``factory()`` builds until it is stopped; the exit code (see the module docstring).

    ``argv``: a full argv, program name first (default ``sys.argv``); ``--ros-args ...`` goes to rclpy.
    """
    argv = list(sys.argv if argv is None else argv)
    parse_node_arguments(prog, description, parameters or {}, argv)
    watch_for_stack_dump_requests()
    quiet_half_built_futures()
    node: Node | None = None
    with StopSignals(restore=False) as stop:
        try:
            rclpy.init(args=argv)
            try:
                node = factory()
            except (*STARTUP_ERRORS, *startup_errors) as exc:
                print(f'{prog}: {exc}', file=sys.stderr)
                return 2
            rclpy.spin(node, SingleThreadedExecutor())
        except (KeyboardInterrupt, ExternalShutdownException):
            pass   # stopped
        except SHUTDOWN_ERRORS as exc:
            if not is_shutdown_error(exc):
                raise
            # an rclpy call raced the shutdown (say, the node was still starting): a stop as well
        except RuntimeError:
            # the stop signal's KeyboardInterrupt, raised while pybind11 was converting an rclpy call's
            # arguments (the executor taking a message), comes out as that call's RuntimeError ("Unable to
            # convert call argument"): a stop too, once a stop signal has arrived. The context is not asked:
            # rclpy shuts it down from its own signal thread, which may not have run yet
            if not stop.received:
                raise
        finally:
            stop.stopping = True   # from here on a signal changes nothing: the clean-up is bounded
            shut_down(node)
    return 0


def shut_down(node: Node | None) -> None:
    """Destroy ``node`` (if any), then shut the global context down and remove rclpy's signal handlers."""
    try:
        if node is not None:
            node.destroy_node()
    finally:
        get_default_context().try_shutdown()
        uninstall_signal_handlers()   # rclpy's; the ones before init (StopSignals) are back
