"""sim_node -> mask_node as real processes over DDS (isolated domain, loopback only).

Uses the ``ros_graph`` / ``graph_client`` fixtures of tests/conftest.py (nerfdyn_common.processes).
"""

from __future__ import annotations

import subprocess

import numpy as np
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import String

from nerfdyn_common.calibration import load_calibration
from nerfdyn_perception.image_codec import decode_color, decode_labels, stamp_ns
from nerfdyn_perception.masks import Masker, load_object_table
from nerfdyn_perception.observation import ObservationSynchronizer
from rosproc import executable

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
CAMERAS = ('cam0', 'cam1', 'cam2', 'cam3')
FRAMES = 12


def test_sim_node_to_mask_node(ros_graph, graph_client):
    # mask_node first: it must wait for the calibration sim_node writes at start-up.
    mask = ros_graph.start('nerfdyn_perception', 'mask_node', '--ros-args', '-p', 'diagnostics_period:=0.5')
    ros_graph.wait_for_log(mask, 'waiting for the calibration file')
    sim = ros_graph.start('nerfdyn_sim', 'sim_node', '--ros-args', '-p', 'rate_hz:=10.0', '-p', 'num_objects:=4',
                          '-p', 'seed:=3', '-p', 'image_width:=80', '-p', 'image_height:=60')
    ros_graph.wait_for_log(sim, 'cell ready')
    ros_graph.wait_for_log(mask, 'mask_node ready')

    node = graph_client.node
    images: dict[str, dict[int, Image]] = {c: {} for c in CAMERAS}
    labels: dict[str, dict[int, Image]] = {c: {} for c in CAMERAS}
    scenes: list[String] = []
    diags: list[DiagnosticArray] = []
    for c in CAMERAS:
        node.create_subscription(Image, f'/{c}/image_raw', lambda m, c=c: images[c].__setitem__(
            stamp_ns(m.header.stamp), m), qos_profile_sensor_data)
        node.create_subscription(Image, f'/{c}/object_labels', lambda m, c=c: labels[c].__setitem__(
            stamp_ns(m.header.stamp), m), qos_profile_sensor_data)
    node.create_subscription(String, '/sim/scene', scenes.append, LATCHED)
    node.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 10)

    def matched(c):
        return sorted(set(images[c]) & set(labels[c]))

    graph_client.spin_until(lambda: all(len(matched(c)) >= FRAMES for c in CAMERAS) and scenes, timeout=30,
                            what=f'{FRAMES} image/label pairs per camera')
    graph_client.spin_for(0.6)   # one more diagnostics period

    # Label stamps are image stamps: (almost) every label has its source image, with the same header.
    for c in CAMERAS:
        inside = [t for t in labels[c] if min(images[c]) <= t <= max(images[c])]
        assert len(matched(c)) >= 0.9 * len(inside), (c, len(matched(c)), len(inside))
        for t in matched(c):
            assert labels[c][t].header.frame_id == images[c][t].header.frame_id == f'{c}_optical_frame'
    # sim_node stamps the four cameras of a frame alike, so their labels match across cameras too
    common = set.intersection(*(set(labels[c]) for c in CAMERAS))
    assert len(common) >= FRAMES // 2

    # The labels are exactly what the table gives on the received images, and only the scene's colors occur.
    table = load_object_table()
    masker = Masker(table)
    scene = yaml.safe_load(scenes[-1].data)
    scene_labels = {table.label_of(o['name']) for o in scene['objects']} | {table.label_of(scene['pusher']['name'])}
    seen = set()
    for c in CAMERAS:
        for t in matched(c):
            img, lab = decode_color(images[c][t]), decode_labels(labels[c][t])
            np.testing.assert_array_equal(lab, masker.labels(img.pixels, img.order))
            seen |= set(np.unique(lab).tolist())
    assert seen - {0} <= scene_labels, (seen, scene_labels)
    assert seen - {0} == scene_labels   # every object and the pusher is visible in some view

    # The same streams assemble into multi-view observations.
    calibration = load_calibration(ros_graph.ros_home / 'nerfdyn' / 'calibration.yaml')
    sync = ObservationSynchronizer(calibration, table, slop_ns=1_000_000)
    observations = []
    for t in sorted(common):
        for c in CAMERAS:
            if t in images[c]:
                obs = sync.add_image(c, t, decode_color(images[c][t]).rgb())
                observations += [obs] if obs is not None else []
            obs = sync.add_labels(c, t, decode_labels(labels[c][t]).copy())
            observations += [obs] if obs is not None else []
    assert observations and observations[0].images.shape == (4, 60, 80, 3)
    np.testing.assert_allclose(observations[0].projections, calibration.projections())

    # diagnostics: every camera OK, camera_info consistent with the calibration
    last = {s.name: s for arr in diags for s in arr.status}
    for c in CAMERAS:
        s = last[f'mask_node: {c}']
        values = {kv.key: kv.value for kv in s.values}
        assert s.level == b'\x00', (s.message, values)
        assert values['camera_info'] == 'ok' and int(values['published']) >= FRAMES

    code = mask.stop()     # SIGINT to the process group: clean exit
    assert code == 0, f'exit code {code}; log:\n{mask.log()}'
    assert 'Traceback' not in mask.log(), mask.log()
    assert sim.running()


def test_mask_node_exits_with_a_clear_message_on_bad_parameters(ros_graph):
    exe = executable('nerfdyn_perception', 'mask_node')
    for args, expected in [(['-p', 'morphology_kernel:=4'], 'morphology_kernel'),
                           (['-p', 'object_table_path:=/nonexistent/table.yaml'], 'cannot read object table')]:
        proc = subprocess.run([exe, '--ros-args', *args], env=ros_graph.env, capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 2, proc.stderr
        assert expected in proc.stderr
    bad = ros_graph.tmp / 'calibration.yaml'
    bad.write_text('frame_id: world\ncameras:\n  - name: cam0\n    width: 64\n')
    proc = subprocess.run([exe, '--ros-args', '-p', f'calibration_path:={bad}'], env=ros_graph.env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "cameras[0] ('cam0'): missing field(s)" in proc.stderr, proc.stderr


def test_help_of_both_executables():
    proc = subprocess.run([executable('nerfdyn_perception', 'hsv_tool'), '--help'], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and '--roi' in proc.stdout and '--bag' in proc.stdout
    proc = subprocess.run([executable('nerfdyn_perception', 'mask_node'), '--help'], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and '--ros-args' in proc.stdout
