"""sim_node -> mask_node -> model_node as real processes over DDS (isolated domain, loopback only).

Checks model_node's outputs against the simulator's ground truth: one center per visible object within
3 cm (the shipped autoencoder gets ~1 cm), latents with the object names, a rendering of the configured
size that is not black, clean diagnostics, and a clean exit on SIGINT. Uses the ``ros_graph`` /
``graph_client`` fixtures of tests/conftest.py.
"""

from __future__ import annotations

import subprocess

import numpy as np
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray, String

from nerfdyn_common.latents import parse_latents
from nerfdyn_perception.image_codec import decode_color, stamp_ns
from rosproc import executable

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
RENDER_W, RENDER_H = 96, 80
TOLERANCE_M = 0.03


def _position(pose) -> np.ndarray:
    return np.array([pose.position.x, pose.position.y, pose.position.z])


def test_sim_mask_model_graph(ros_graph, graph_client):
    model = ros_graph.start(
        'nerfdyn_model', 'model_node', '--ros-args', '-p', 'num_threads:=1', '-p', 'max_rate_hz:=4.0',
        '-p', f'render_width:={RENDER_W}', '-p', f'render_height:={RENDER_H}', '-p', 'diagnostics_period:=0.5')
    sim = ros_graph.start('nerfdyn_sim', 'sim_node', '--ros-args', '-p', 'rate_hz:=5.0', '-p', 'num_objects:=4',
                          '-p', 'seed:=3', '-p', 'image_width:=64', '-p', 'image_height:=64')
    mask = ros_graph.start('nerfdyn_perception', 'mask_node')
    ros_graph.wait_for_log(sim, 'cell ready')
    ros_graph.wait_for_log(mask, 'mask_node ready')
    ros_graph.wait_for_log(model, 'model_node ready', timeout=30)

    node = graph_client.node
    centers: list[PoseArray] = []
    latents: list[Float32MultiArray] = []
    renders: list[Image] = []
    object_gt: dict[int, PoseArray] = {}
    pusher_gt: dict[int, PoseStamped] = {}
    scenes: list[String] = []
    diags: list[DiagnosticArray] = []
    node.create_subscription(PoseArray, '/nerfdyn/object_centers', centers.append, RELIABLE)
    node.create_subscription(Float32MultiArray, '/nerfdyn/latents', latents.append, RELIABLE)
    node.create_subscription(Image, '/nerfdyn/render', renders.append, qos_profile_sensor_data)
    node.create_subscription(PoseArray, '/sim/object_poses',
                             lambda m: object_gt.__setitem__(stamp_ns(m.header.stamp), m), RELIABLE)
    node.create_subscription(PoseStamped, '/sim/pusher_pose',
                             lambda m: pusher_gt.__setitem__(stamp_ns(m.header.stamp), m), RELIABLE)
    node.create_subscription(String, '/sim/scene', scenes.append, LATCHED)
    node.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 10)

    def with_ground_truth() -> list[PoseArray]:
        return [c for c in centers if stamp_ns(c.header.stamp) in object_gt and stamp_ns(c.header.stamp) in pusher_gt]

    graph_client.spin_until(lambda: len(with_ground_truth()) >= 2 and renders and len(latents) >= 2 and scenes,
                            timeout=30, what='two encodings with ground truth and a rendering')

    def model_status():
        statuses = [s for arr in diags for s in arr.status if s.name == 'model_node']
        return {kv.key: kv.value for kv in statuses[-1].values} if statuses else {}

    # the diagnostics that count both encodings (a fixed wait raced the diagnostics timer under load)
    graph_client.spin_until(lambda: int(model_status().get('encodings', 0)) >= 2, timeout=10,
                            what='model_node diagnostics counting two encodings')

    # one center per visible object (the pusher and the 4 boxes), in the latents' order, within 3 cm
    scene = yaml.safe_load(scenes[-1].data)
    box_names = [o['name'] for o in scene['objects']]
    pusher_name = scene['pusher']['name']
    names, z = parse_latents([(d.label, d.size, d.stride) for d in latents[-1].layout.dim], latents[-1].data,
                             latents[-1].layout.data_offset)
    assert set(names) == {*box_names, pusher_name} and len(names) == 5, (names, box_names)
    assert z.shape[0] == 5 and np.all(np.isfinite(z))
    for msg in with_ground_truth():
        t = stamp_ns(msg.header.stamp)
        assert msg.header.frame_id == 'world' and len(msg.poses) == len(names)
        truth = {n: _position(p) for n, p in zip(box_names, object_gt[t].poses, strict=True)}
        truth[pusher_name] = _position(pusher_gt[t].pose)
        errors = {n: float(np.linalg.norm(_position(p) - truth[n])) for n, p in zip(names, msg.poses, strict=True)}
        assert max(errors.values()) < TOLERANCE_M, errors
        assert all(p.orientation.w == 1.0 for p in msg.poses)

    # the rendering: configured size, stamped like an encoding, objects drawn on black
    r = renders[-1]
    assert (r.width, r.height, r.encoding) == (RENDER_W, RENDER_H, 'rgb8')
    assert r.header.frame_id == 'virtual_optical_frame'
    assert stamp_ns(r.header.stamp) in {stamp_ns(c.header.stamp) for c in centers}
    rgb = decode_color(r).rgb()
    assert (rgb.max(axis=-1) > 40).mean() > 0.02, 'the rendering is (nearly) all black'

    values = model_status()
    assert int(values['encodings']) >= 2 and values['errors'] == '0', values
    assert values['objects_seen'] == '5' and float(values['last_encode_ms']) > 0

    # bad input is counted, never a crash: a mono8 "camera image" and a label image of the wrong size
    bad_image = node.create_publisher(Image, '/cam0/image_raw', qos_profile_sensor_data)
    bad_labels = node.create_publisher(Image, '/cam0/object_labels', qos_profile_sensor_data)
    graph_client.spin_until(lambda: bad_image.get_subscription_count() >= 2 and bad_labels.get_subscription_count(),
                            timeout=10, what='model_node subscribing the test publishers')
    n0 = len(diags)

    def errors_counted() -> bool:
        bad_image.publish(Image(height=64, width=64, encoding='mono8', step=64, data=bytes(64 * 64)))
        bad_labels.publish(Image(height=32, width=32, encoding='mono8', step=32, data=bytes(32 * 32)))
        last = [s for arr in diags[n0:] for s in arr.status if s.name == 'model_node']
        v = {kv.key: kv.value for kv in last[-1].values} if last else {}
        return int(v.get('errors_encoding', 0)) >= 1 and int(v.get('errors_size', 0)) >= 1

    graph_client.spin_until(errors_counted, timeout=10, what='the bad images counted on /diagnostics')
    assert model.running()

    code = model.stop()     # SIGINT to the process group: clean exit
    assert code == 0, f'exit code {code}; log:\n{model.log()}'
    assert 'Traceback' not in model.log(), model.log()
    assert sim.running() and mask.running()


def test_model_node_exits_with_a_clear_message_on_bad_parameters(ros_graph):
    exe = executable('nerfdyn_model', 'model_node')
    for args, expected in [(['-p', 'max_rate_hz:=0.0'], 'max_rate_hz'),
                           (['-p', 'render_eye:=[0.0,0.0,0.02]'], 'coincide'),
                           (['-p', 'checkpoint_path:=/nonexistent/checkpoint.pt'], 'no such checkpoint')]:
        proc = subprocess.run([exe, '--ros-args', *args], env=ros_graph.env, capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 2, (args, proc.stdout, proc.stderr)
        assert expected in proc.stderr, (args, proc.stderr)
    proc = subprocess.run([exe, '--help'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and 'render_camera' in proc.stdout and '--ros-args' in proc.stdout
