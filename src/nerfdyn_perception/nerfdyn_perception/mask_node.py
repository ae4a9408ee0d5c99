"""``mask_node``: color-threshold object labels for every calibrated camera.

Subscribes each camera's ``image_topic`` (from the calibration YAML, sensor-data QoS) and publishes
``/<camera>/object_labels`` (sensor_msgs/Image mono8, 0 = background, k = k-th object table entry)
with the source image's header. Accepts rgb8, bgr8, rgba8 and bgra8; images in another encoding, or
whose size disagrees with the calibration, are dropped with a counted, rate-limited warning. Each
camera_info is checked against the calibration (size, K, zero distortion). Status goes to /diagnostics.

If the calibration file does not exist yet (sim_node writes it at start-up), the node waits for it.

It keeps nothing by stamp, but reports a jump back in time (image stamps ``time_jump_tolerance_s`` older
than the newest seen, or /clock going back: a looped bag) with one warning and ``time_jumps`` on
/diagnostics, and labels on: the nodes downstream start afresh.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from nerfdyn_common import node_kit as kit
from nerfdyn_common.calibration import (
    Calibration,
    PinholeCamera,
    camera_info_problems,
    default_calibration_path,
)
from nerfdyn_common.node_kit import floats, ints
from nerfdyn_common.node_runner import StartupError, guarded_publisher, on_clock_jump_back, run_node
from nerfdyn_common.status import MASK_STATUS, OK, WARN
from nerfdyn_common.time_jumps import JUMP, TimeJumpDetector
from nerfdyn_common.topics import LABELS_TOPIC
from nerfdyn_perception.image_codec import ImageRejected, decode_color, label_image_cdr, parse_image_cdr
from nerfdyn_perception.masks import MaskConfig, Masker, ObjectTable, TableError, load_object_table
from nerfdyn_perception.node_stats import CameraStats
from nerfdyn_perception.observation_subscriber import SubscriberError, labels_topics

# name: (default, description, descriptor constraints); all read-only
PARAMETERS: dict[str, tuple] = {
    'calibration_path': ('', 'calibration YAML (default $ROS_HOME/nerfdyn/calibration.yaml); '
                             'cameras and image topics come from it', {}),
    'object_table_path': ('', 'object table YAML (default: the packaged table matching the sim palette)', {}),
    'labels_topic': (LABELS_TOPIC, 'label topic per camera; {camera} = calibration camera name', {}),
    'morphology_kernel': (0, 'side of the median filter on the label images: odd 1..15 (1 = off), or 0 = '
                             'auto (3 for images >= 240 px on the short side, off for smaller ones)',
                          ints(0, 15)),
    'diagnostics_period': (1.0, 'seconds between /diagnostics reports', floats(0.05, 60.0)),
    'warn_period': (5.0, 'at most one warning per camera and reason in this many seconds', floats(0.0, 3600.0)),
    'time_jump_tolerance_s': (1.0, 'image stamps this much (s) older than the newest seen, or the clock going '
                                   'back by this much, are a jump back in time (counted as time_jumps)',
                              floats(0.001, 3600.0)),
    'check_camera_info': (True, 'compare each camera_info with the calibration (size, K, distortion)', {}),
    'k_tolerance': (1e-3, 'largest accepted difference per K element between camera_info and calibration',
                    floats(0.0, 1e6)),
}


class MaskNode(Node):
    """Thin adapter around ``masks.Masker``; see the module docstring for topics."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__('mask_node', **node_kwargs)
        p = kit.declare_parameters(self, PARAMETERS)
        kit.require_camera_placeholder('labels_topic', p['labels_topic'])
        self.calibration_path = Path(p['calibration_path'] or default_calibration_path())
        self.labels_topic_format = p['labels_topic']
        self.diagnostics_period = p['diagnostics_period']
        self.check_camera_info = p['check_camera_info']
        self.k_tolerance = p['k_tolerance']
        self.jump_tolerance_ns = round(p['time_jump_tolerance_s'] * 1e9)
        self.time_jumps: TimeJumpDetector | None = None
        self._warn = kit.Warnings(self, p['warn_period'])
        with kit.startup_errors(ValueError, prefix='parameter morphology_kernel: '):
            config = MaskConfig(median_kernel=p['morphology_kernel'])
        with kit.startup_errors(TableError):
            self.table: ObjectTable = load_object_table(p['object_table_path'] or None)
        self.masker = Masker(self.table, config)
        self.calibration: Calibration | None = None
        self.stats: dict[str, CameraStats] = {}
        self.labels_topics: dict[str, str] = {}
        self._label_pubs = {}
        self._last_diag = time.monotonic()
        self._diagnostics = kit.DiagnosticsPublisher(self)
        kit.steady_timer(self, self.diagnostics_period, self._publish_diagnostics)
        kit.CalibrationWaiter(self, self.calibration_path, self._set_up, self._warn)

    # ------------------------------------------------------------------ set-up
    def _set_up(self, calibration: Calibration) -> None:
        try:
            topics = labels_topics(calibration, self.labels_topic_format)
        except SubscriberError as exc:
            raise StartupError(str(exc)) from None
        self.calibration, self.labels_topics = calibration, topics
        self.time_jumps = TimeJumpDetector(calibration.names, self.jump_tolerance_ns)
        self._clock_jumps = on_clock_jump_back(self, self.jump_tolerance_ns, self._on_clock_back)
        for cam in calibration.cameras:
            self.stats[cam.name] = CameraStats()
            try:
                self._label_pubs[cam.name] = guarded_publisher(self, Image, topics[cam.name], qos_profile_sensor_data)
            except InvalidTopicNameException as exc:
                raise StartupError(f'labels_topic {self.labels_topic_format!r} gives an invalid topic name '
                                   f'{topics[cam.name]!r} for camera {cam.name!r}: {exc}') from exc
            # raw=True: CDR bytes in, CDR bytes out (image_codec), no Python message objects per image
            self.create_subscription(Image, cam.image_topic, lambda data, c=cam: self._on_image(c, data),
                                     qos_profile_sensor_data, raw=True)
            if self.check_camera_info:
                self.create_subscription(CameraInfo, cam.camera_info_topic,
                                         lambda msg, c=cam: self._on_camera_info(c, msg), qos_profile_sensor_data)
            else:
                self.stats[cam.name].camera_info = 'not checked'
        c0 = calibration.cameras[0]
        self.get_logger().info(
            f'mask_node ready: {len(calibration.cameras)} cameras ({", ".join(calibration.names)}), '
            f'{c0.width}x{c0.height}; object table {self.table.source} ({len(self.table.entries)} entries); '
            f'labels on {self.labels_topic_format}; calibration {self.calibration_path}')

    # ------------------------------------------------------------------ callbacks

    def _on_image(self, cam: PinholeCamera, data: bytes) -> None:
        t0 = time.perf_counter()
        st = self.stats[cam.name]
        try:
            msg = parse_image_cdr(data)
            img = decode_color(msg, (cam.width, cam.height))
        except ImageRejected as exc:
            st.record_rejected(exc.reason)
            self._warn((cam.name, exc.reason), f'{cam.name}: dropped an image from {cam.image_topic}: {exc}; '
                                             f'{st.rejected[exc.reason]} dropped for this reason so far')
            return
        if self.time_jumps.check(cam.name, msg.stamp_ns) == JUMP:
            self._warn_time_jump()
        labels = self.masker.labels(img.pixels, img.order)
        self._label_pubs[cam.name].publish(label_image_cdr(msg, labels))   # same header bytes as the source
        st.record_published(msg.stamp_ns, (time.perf_counter() - t0) * 1e3)

    def _on_clock_back(self, now_ns: int) -> None:
        if self.time_jumps.clock_jumped(now_ns):
            self._warn_time_jump()

    def _warn_time_jump(self) -> None:
        self.get_logger().warn(f'{self.time_jumps.describe_last()}: a bag started over or a clock was reset '
                               f'({self.time_jumps.jumps} time jumps so far)')

    def _on_camera_info(self, cam: PinholeCamera, msg: CameraInfo) -> None:
        st = self.stats[cam.name]
        problems = camera_info_problems(cam, msg.width, msg.height, msg.k, msg.d, self.k_tolerance)
        text = '; '.join(problems) if problems else 'ok'
        if problems:
            self._warn((cam.name, 'camera_info'), f'{cam.name}: camera_info on {cam.camera_info_topic} disagrees with '
                                                f'the calibration {self.calibration_path}: {text}')
        st.camera_info, st.camera_info_ok = text, not problems

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        period = max(now - self._last_diag, 1e-6)
        self._last_diag = now
        statuses = []
        if self.calibration is None:
            waiting = f'waiting for calibration {self.calibration_path}'
            statuses.append(kit.diagnostic_status(MASK_STATUS, WARN, waiting, {}))
        else:
            for cam in self.calibration.cameras:
                level, message, values = self.stats[cam.name].report(period)
                values.update(image_topic=cam.image_topic, labels_topic=self.labels_topics[cam.name])
                statuses.append(kit.diagnostic_status(f'{MASK_STATUS}: {cam.name}', level, message, values, cam.name))
            worst = max(s.level[0] if isinstance(s.level, bytes) else s.level for s in statuses)
            statuses.insert(0, kit.diagnostic_status(MASK_STATUS, worst, 'ok' if worst == OK else 'see cameras', {
                'calibration': str(self.calibration_path), 'object_table': self.table.source,
                'time_jumps': str(self.time_jumps.jumps),
                'morphology_kernel': str(self.masker.config.median_kernel),
                'median_kernel_in_use': str(self.masker.config.kernel_for(cam.height, cam.width))}))
        self._diagnostics.publish(*statuses)


def main(args: list[str] | None = None) -> int:
    """Entry point; ``args`` is a full argv (program name first), default ``sys.argv``."""
    # SingleThreadedExecutor (run_node's): rclpy.experimental.EventsExecutor (lower overhead) fires no timers
    # and delivers no messages with these wheels (rclpy 7.1.6, checked).
    return run_node(MaskNode, prog='mask_node', parameters=PARAMETERS, argv=args,
                    description='Color-threshold object labels for every calibrated camera: /<camera>/object_labels '
                                '(mono8),\nstatus on /diagnostics.')


if __name__ == '__main__':
    sys.exit(main())
