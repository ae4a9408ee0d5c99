"""The pieces every nerfdyn node is built from: its parameter table, rate-limited warnings, the calibration
it may have to wait for, and its /diagnostics publisher.

Housekeeping timers (encode polls, /diagnostics, the calibration wait) run on the steady clock
(``steady_timer``): a ROS-clock timer stands still under ``use_sim_time`` whenever /clock does, e.g. after a
replay ends, and would leave a queued observation unencoded.

A node's parameters are one table, ``name: (default, description, constraints)`` (constraints: ``floats(lo, hi)``,
``ints(lo, hi)`` or ``{}``); ``declare_parameters`` declares them read-only with those descriptors (rclpy then
rejects an out-of-range value at start-up: ``run_node`` exits 2 with one line) and ``run_node`` lists them in
``--help``. Keys and values of the statuses: ``nerfdyn_common.status``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.timer import Timer

from nerfdyn_common.calibration import Calibration, CalibrationError, load_calibration
from nerfdyn_common.node_runner import StartupError, guarded_publisher
from nerfdyn_common.status import ERROR, OK, RateLimiter
from nerfdyn_common.topics import DIAGNOSTICS_TOPIC, RELIABLE, qos_profile

CALIBRATION_RETRY_S = 0.25


def steady_timer(node: Node, period_s: float, callback: Callable[[], None]) -> Timer:
    """A timer on the steady clock: it fires every ``period_s`` of real time whatever /clock does."""
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def floats(lo: float, hi: float) -> dict:
    """Descriptor constraint: a float in [lo, hi]."""
    return {'floating_point_range': [FloatingPointRange(from_value=lo, to_value=hi)]}


def ints(lo: int, hi: int) -> dict:
    """Descriptor constraint: an integer in [lo, hi]."""
    return {'integer_range': [IntegerRange(from_value=lo, to_value=hi, step=1)]}


def declare_parameters(node: Node, table: Mapping[str, tuple]) -> dict[str, Any]:
    """Declare every parameter of ``table`` read-only with its description and range; their values by name."""
    values = {}
    for name, (default, doc, extra) in table.items():
        desc = ParameterDescriptor(description=doc, read_only=True, **extra)
        values[name] = node.declare_parameter(name, default, desc).value
    return values


def require_camera_placeholder(name: str, value: str) -> None:
    """A per-camera topic pattern must contain ``{camera}`` (one topic per camera)."""
    if '{camera}' not in value:
        raise StartupError(f'{name} {value!r} must contain {{camera}} (one topic per camera)')


@contextmanager
def startup_errors(*errors: type[Exception], prefix: str = '') -> Iterator[None]:
    """Turn a set-up step's own configuration errors into a ``StartupError`` (exit 2 with one line)."""
    try:
        yield
    except errors as exc:
        raise StartupError(f'{prefix}{exc}') from exc


class Warnings:
    """At most one warning per key every ``period_s``; the next one says how many were left out."""

    def __init__(self, node: Node, period_s: float) -> None:
        self._logger = node.get_logger()
        self._limiter = RateLimiter(period_s)

    def __call__(self, key: Hashable, text: str) -> bool:
        emit, suppressed = self._limiter.allow(key, time.monotonic())
        if emit:
            more = f' ({suppressed} more since the last warning)' if suppressed else ''
            self._logger.warn(text + more)
        return emit


class CalibrationWaiter:
    """Load the calibration now, or once the file appears (sim_node writes it at start-up).

    ``on_calibration`` sets the node up for it; a file that exists but is invalid is a ``StartupError``.
    """

    def __init__(self, node: Node, path: Path, on_calibration: Callable[[Calibration], None],
                 warn: Warnings) -> None:
        self._node, self.path, self._on_calibration, self._warn = node, Path(path), on_calibration, warn
        self.calibration: Calibration | None = None
        self._timer = None
        if not self._try():
            node.get_logger().info(f'waiting for the calibration file {self.path}')
            self._timer = steady_timer(node, CALIBRATION_RETRY_S, self._retry)

    def _try(self) -> bool:
        if not self.path.exists():
            return False
        try:
            calibration = load_calibration(self.path)
        except CalibrationError as exc:
            raise StartupError(str(exc)) from exc
        self._on_calibration(calibration)
        self.calibration = calibration
        return True

    def _retry(self) -> None:
        if self._try():
            self._timer.cancel()
            self._node.destroy_timer(self._timer)
            return
        self._warn(('calibration', 'missing'), f'still waiting for the calibration file {self.path}')


def diagnostic_status(name: str, level: int, message: str, values: Mapping[str, Any],
                      hardware_id: str = '') -> DiagnosticStatus:
    """A ``DiagnosticStatus`` (level clamped to OK..ERROR, every value as text)."""
    level = min(max(int(level), OK), ERROR)
    return DiagnosticStatus(level=bytes([level]), name=name, message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()])


class DiagnosticsPublisher:
    """The node's ``/diagnostics`` publisher (reliable, depth 10; silent once rclpy is down)."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self._pub = guarded_publisher(node, DiagnosticArray, DIAGNOSTICS_TOPIC, qos_profile(RELIABLE))

    def publish(self, *statuses: DiagnosticStatus) -> None:
        arr = DiagnosticArray(status=list(statuses))
        arr.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(arr)
