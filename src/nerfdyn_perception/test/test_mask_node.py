"""mask_node in this process, over DDS: accepted and rejected encodings, camera_info check,
waiting for the calibration, diagnostics, start-up errors.

Each test gets its own rclpy context and domain id, localhost-only discovery, and camera names
salted with the pid (so a concurrent test run on the same machine cannot cross-talk).
"""

from __future__ import annotations

import itertools
import os
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from nerfdyn_common.calibration import write_calibration
from nerfdyn_perception.image_codec import color_fields, encode_rgb, stamp_ns
from nerfdyn_perception.mask_node import MaskNode, StartupError
from nerfdyn_perception.masks import MaskConfig, Masker, load_object_table
from nerfdyn_sim.cameras import RigConfig, side_view_rig
from nerfdyn_sim.palette import OBJECT_COLORS, PUSHER_COLOR

W, H = 32, 24
_domains = itertools.count()


def _domain_id() -> int:
    return 1 + (os.getpid() * 13 + 57 * next(_domains)) % 101


def _cameras(n: int = 2):
    prefix = f'p{os.getpid()}'
    return [c.renamed(f'{prefix}c{i}')
            for i, c in enumerate(side_view_rig(RigConfig(width=W, height=H, num_cameras=n)))]


def _scene_image() -> np.ndarray:
    """(H, W, 3) RGB: a gray table with stripes of five palette colors at two shades."""
    rgb = np.full((H, W, 3), 153, np.uint8)
    colors = [PUSHER_COLOR, *OBJECT_COLORS[::2]]
    for i, c in enumerate(colors):
        rgb[4:12, 2 + 6 * i: 6 + 6 * i] = np.round(np.array(c.rgb) * 255)
        rgb[12:20, 2 + 6 * i: 6 + 6 * i] = np.round(np.array(c.rgb) * 160)
    return rgb


class Harness:
    """mask_node plus a tester node in one context; spins both."""

    def __init__(self, ctx, calibration_path, **params):
        overrides = {'calibration_path': str(calibration_path), 'diagnostics_period': 0.1, 'warn_period': 0.0,
                     **params}
        self.node = MaskNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        self.tester = rclpy.create_node('tester', context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(self.tester)
        self.labels: dict[str, list[Image]] = {}
        self.diagnostics: list[DiagnosticArray] = []
        self.tester.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append, 10)
        self._pubs = {}

    def watch_labels(self, camera: str) -> None:
        self.labels[camera] = []
        self.tester.create_subscription(Image, f'/{camera}/object_labels', self.labels[camera].append,
                                        qos_profile_sensor_data)

    def publish(self, topic: str, msg) -> None:
        if topic not in self._pubs:
            self._pubs[topic] = self.tester.create_publisher(type(msg), topic, qos_profile_sensor_data)
        self._pubs[topic].publish(msg)

    def spin_until(self, predicate, timeout: float = 10.0, what: str = 'condition', repeat=None) -> None:
        end = time.monotonic() + timeout
        next_repeat = 0.0
        while time.monotonic() < end:
            if predicate():
                return
            if repeat is not None and time.monotonic() >= next_repeat:
                repeat()     # best-effort QoS: re-send until discovery has matched the endpoints
                next_repeat = time.monotonic() + 0.25
            self.executor.spin_once(timeout_sec=0.02)
        raise AssertionError(f'timed out after {timeout} s waiting for {what}')

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def status(self, name: str):
        for arr in reversed(self.diagnostics):
            for s in arr.status:
                if s.name == name:
                    return s
        return None

    def close(self) -> None:
        for n in (self.node, self.tester):
            self.executor.remove_node(n)
            n.destroy_node()


@pytest.fixture
def ctx(tmp_path, monkeypatch):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'ros_home'))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=_domain_id())
    yield context
    rclpy.shutdown(context=context)


@pytest.fixture
def cams():
    return _cameras()


@pytest.fixture
def harness(ctx, tmp_path, cams):
    h = Harness(ctx, write_calibration(tmp_path / 'calibration.yaml', cams))
    yield h
    h.close()


def _image_msg(pixels: np.ndarray, enc: str, sec: int, **override) -> Image:
    msg = Image(**{**color_fields(pixels, enc), **override})
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, 123
    msg.header.frame_id = 'optical'
    return msg


def _labels_array(msg: Image) -> np.ndarray:
    return np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)[:, :msg.width]


def test_each_accepted_encoding_is_labelled_with_the_source_header(ctx, tmp_path, cams):
    harness = Harness(ctx, write_calibration(tmp_path / 'calibration.yaml', cams), morphology_kernel=3)
    try:
        _check_accepted_encodings(harness, cams)
    finally:
        harness.close()


def _check_accepted_encodings(harness, cams):
    cam = cams[0].name
    harness.watch_labels(cam)
    rgb = _scene_image()
    rgb[22, 30] = np.round(np.array(OBJECT_COLORS[1].rgb) * 255)    # a speckle: the 3x3 median removes it
    expected = Masker(load_object_table(), MaskConfig(3)).labels(rgb)
    assert len(np.unique(expected)) == 6 and expected[22, 30] == 0
    for sec, enc in enumerate(['rgb8', 'bgr8', 'rgba8', 'bgra8'], start=100):
        msg = _image_msg(encode_rgb(rgb, enc), enc, sec)
        harness.spin_until(lambda s=sec: any(m.header.stamp.sec == s for m in harness.labels[cam]),
                           what=f'labels of a {enc} image',
                           repeat=lambda m=msg: harness.publish(f'/{cam}/image_raw', m))
        out = next(m for m in harness.labels[cam] if m.header.stamp.sec == sec)
        assert out.encoding == 'mono8' and (out.width, out.height) == (W, H)
        assert out.header.frame_id == 'optical' and out.header.stamp.nanosec == 123
        np.testing.assert_array_equal(_labels_array(out), expected, err_msg=enc)
    assert harness.node.stats[cam].published >= 4
    assert sum(harness.node.stats[cam].rejected.values()) == 0


def test_rejected_images_are_counted_and_never_labelled(harness, cams):
    cam = cams[0].name
    harness.watch_labels(cam)
    topic = f'/{cam}/image_raw'
    rgb = _scene_image()
    gray = rgb[..., 0].copy()
    small = rgb[:12, :16].copy()
    bad = [
        ('encoding', _image_msg(rgb, 'rgb8', 200, encoding='mono8', step=W, data=gray.tobytes())),
        ('encoding', _image_msg(rgb, 'rgb8', 201, encoding='16UC1', step=2 * W, data=gray.tobytes() * 2)),
        ('encoding', _image_msg(rgb, 'rgb8', 202, encoding='yuv422', step=2 * W, data=gray.tobytes() * 2)),
        ('size', _image_msg(encode_rgb(small, 'bgr8'), 'bgr8', 203)),
        ('data', _image_msg(rgb, 'rgb8', 204, data=rgb.tobytes()[:-10])),
    ]
    stats = harness.node.stats[cam]
    good_stamps = []
    for i, (reason, msg) in enumerate(bad):
        before = stats.rejected[reason]
        harness.spin_until(lambda r=reason, b=before: stats.rejected[r] > b, what=f'rejection ({reason})',
                           repeat=lambda m=msg: harness.publish(topic, m))
        # a good image after each bad one: its labels arrive, the bad one's never do
        good = _image_msg(rgb, 'rgb8', 300 + i)
        good_stamps.append(300 + i)
        harness.spin_until(lambda s=300 + i: any(m.header.stamp.sec == s for m in harness.labels[cam]),
                           what='labels of the good image', repeat=lambda m=good: harness.publish(topic, m))
    assert {m.header.stamp.sec for m in harness.labels[cam]} == set(good_stamps)
    assert stats.rejected['encoding'] >= 3 and stats.rejected['size'] >= 1 and stats.rejected['data'] >= 1

    def diag_counts_reported():
        s = harness.status(f'mask_node: {cam}')
        if s is None:
            return False
        values = {kv.key: kv.value for kv in s.values}
        return all(int(values[f'rejected_{r}']) == stats.rejected[r] for r in ('encoding', 'size', 'data'))

    harness.spin_until(diag_counts_reported, what='/diagnostics with the rejection counters')
    levels = {s.level for arr in harness.diagnostics for s in arr.status if s.name == f'mask_node: {cam}'}
    assert b'\x01' in levels   # WARN while rejecting


def test_camera_info_mismatch_is_an_error_on_diagnostics(harness, cams):
    cam = cams[1]
    name = f'mask_node: {cam.name}'

    def info(k):
        return CameraInfo(width=W, height=H, k=list(k), d=[0.0] * 5, distortion_model='plumb_bob')

    wrong = cam.K.reshape(-1).copy()
    wrong[0] *= 1.1
    harness.spin_until(lambda: (s := harness.status(name)) is not None and s.level == b'\x02',
                       what='ERROR status', repeat=lambda: harness.publish(f'/{cam.name}/camera_info', info(wrong)))
    s = harness.status(name)
    assert 'camera_info disagrees' in s.message and 'K ' in s.message
    assert harness.status('mask_node').level == b'\x02'
    harness.spin_until(lambda: {kv.key: kv.value for kv in harness.status(name).values}['camera_info'] == 'ok',
                       what='camera_info ok', repeat=lambda: harness.publish(f'/{cam.name}/camera_info',
                                                                              info(cam.K.reshape(-1))))
    assert harness.node.stats[cam.name].camera_info_ok is True


def test_waits_for_the_calibration_file(ctx, tmp_path, cams):
    path = tmp_path / 'later' / 'calibration.yaml'
    h = Harness(ctx, path)
    try:
        h.spin_until(lambda: (s := h.status('mask_node')) is not None and 'waiting for calibration' in s.message,
                     what='waiting status')
        assert h.node.calibration is None
        write_calibration(path, cams)
        h.spin_until(lambda: h.node.calibration is not None, what='calibration loaded')
        cam = cams[1].name
        h.watch_labels(cam)
        msg = _image_msg(_scene_image(), 'rgb8', 7)
        h.spin_until(lambda: len(h.labels[cam]) > 0, what='labels after the calibration appeared',
                     repeat=lambda: h.publish(f'/{cam}/image_raw', msg))
        assert stamp_ns(h.labels[cam][0].header.stamp) == 7 * 10**9 + 123
    finally:
        h.close()


def test_startup_errors(ctx, tmp_path, cams):
    calib = write_calibration(tmp_path / 'calibration.yaml', cams)
    with pytest.raises(StartupError, match='cannot read object table'):
        MaskNode(context=ctx, parameter_overrides=[Parameter('object_table_path', value=str(tmp_path / 'x.yaml'))])
    with pytest.raises(StartupError, match=r'must contain \{camera\}'):
        MaskNode(context=ctx, parameter_overrides=[Parameter('labels_topic', value='/labels')])
    with pytest.raises(StartupError, match=rf"invalid topic name '/{cams[0].name}/la bels' for camera"):
        MaskNode(context=ctx, parameter_overrides=[Parameter('calibration_path', value=str(calib)),
                                                   Parameter('labels_topic', value='/{camera}/la bels')])
    with pytest.raises(StartupError, match=r'morphology_kernel: median_kernel must be 0 \(auto\) or an odd'):
        MaskNode(context=ctx, parameter_overrides=[Parameter('morphology_kernel', value=4)])
    with pytest.raises(InvalidParameterValueException):
        MaskNode(context=ctx, parameter_overrides=[Parameter('morphology_kernel', value=17)])
    with pytest.raises(InvalidParameterValueException):
        MaskNode(context=ctx, parameter_overrides=[Parameter('diagnostics_period', value=0.0)])
    bad = tmp_path / 'bad.yaml'
    bad.write_text(calib.read_text().replace('width: 32', 'width: -32', 1))
    with pytest.raises(StartupError, match=rf"cameras\[0\] \('{cams[0].name}'\): width"):
        MaskNode(context=ctx, parameter_overrides=[Parameter('calibration_path', value=str(bad))])
