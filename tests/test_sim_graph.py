"""sim_node, record and replay as real processes over DDS (isolated domain, loopback only)."""

import math
import re
import signal
import time

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from nerfdyn_common.dataset import load_episode
from nerfdyn_sim.datagen import DatagenConfig, generate

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
RATE_HZ = 10.0


def _start_sim(graph, *params):
    args = ['--ros-args', '-p', f'rate_hz:={RATE_HZ}', *[a for p in params for a in ('-p', p)]]
    sim = graph.start('nerfdyn_sim', 'sim_node', *args)
    graph.wait_for_log(sim, 'cell ready')
    return sim


def _bag_counts(bag):
    with AnyReader([bag]) as reader:
        counts = {c.topic: 0 for c in reader.connections}
        for conn, _, _ in reader.messages():
            counts[conn.topic] += 1
    return counts


def _printed_counts(log):
    return {m.group(1): int(m.group(2)) for m in re.finditer(r'^\s+(/\S+)\s+(\d+)$', log, re.M)}


@pytest.mark.parametrize('stop_signal', [signal.SIGINT, signal.SIGTERM])
def test_record_sim_node_for_three_seconds(ros_graph, stop_signal):
    sim = _start_sim(ros_graph)
    cal = ros_graph.ros_home / 'nerfdyn' / 'calibration.yaml'
    assert cal.is_file() and len(yaml.safe_load(cal.read_text())['cameras']) == 4
    bag = ros_graph.tmp / 'rec'
    rec = ros_graph.start('nerfdyn_sim', 'record', '--out', str(bag))
    ros_graph.wait_for_log(rec, 'record: first message')   # DDS discovery takes up to ~3 s
    time.sleep(3.0)
    assert rec.stop(stop_signal) == 0
    assert sim.running()
    log = rec.log()
    print(log)   # the per-topic counts, for the record
    counts = _bag_counts(bag)
    assert _printed_counts(log) == counts, 'the printed counts are what the bag holds'
    for cam in range(4):
        n = counts[f'/cam{cam}/image_raw']
        assert 0.7 * RATE_HZ * 3 <= n <= 1.2 * RATE_HZ * 3 + 2, f'cam{cam}: {n} images in 3 s at {RATE_HZ} Hz'
        assert counts[f'/cam{cam}/camera_info'] == pytest.approx(n, abs=2)
    assert counts['/sim/scene'] == 1
    with open(next(bag.glob('*.mcap')), 'rb') as f:   # the mcap library opens it too
        assert make_reader(f).get_summary().statistics.message_count == sum(counts.values())
    ep = load_episode(bag)
    assert len(ep.frames) >= counts['/cam0/image_raw'] - 2 and not ep.problems
    assert ep.frames[0].object_names and ep.frames[0].pusher_name == 'red'


def test_rejected_commands_are_counted_and_never_executed(ros_graph, graph_client):
    _start_sim(ros_graph, 'seed:=4')
    node = graph_client.node
    pusher, diag = [], []
    node.create_subscription(PoseStamped, '/sim/pusher_pose', pusher.append, RELIABLE)
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, RELIABLE)
    cmd_pub = node.create_publisher(PoseStamped, '/pusher/cmd_pose', RELIABLE)
    graph_client.spin_until(lambda: pusher and cmd_pub.get_subscription_count() > 0, 15, 'sim_node')
    start = pusher[-1].pose.position
    x0, y0, z0 = start.x, start.y, 0.045

    def send(x, y, z, frame='world'):
        msg = PoseStamped()
        msg.header.frame_id = frame
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, y, z
        msg.pose.orientation.w = 1.0
        cmd_pub.publish(msg)
        graph_client.spin_for(0.3)

    send(math.nan, y0, z0)
    send(x0, math.inf, z0)
    send(0.5, 0.0, z0)                  # outside the workspace
    send(x0 + 0.05, y0, z0)             # more than one step
    send(x0, y0, 0.2)                   # off the push height
    send(x0, y0, z0, frame='map')       # wrong frame
    graph_client.spin_for(0.5)
    p = pusher[-1].pose.position
    assert np.hypot(p.x - x0, p.y - y0) < 1e-3, 'no rejected command may move the pusher'
    dx = 0.015 if x0 < 0 else -0.015
    send(x0 + dx, y0, z0)               # a valid step
    graph_client.spin_until(lambda: abs(pusher[-1].pose.position.x - (x0 + dx)) < 2e-3, 5, 'the valid step')

    def counts():
        if not diag:
            return {}
        return {kv.key: kv.value for kv in diag[-1].status[0].values}

    graph_client.spin_until(lambda: counts().get('accepted') == '1', 5, 'diagnostics with the accepted step')
    c = counts()
    assert (c['non_finite'], c['outside_workspace'], c['step_too_long'], c['off_push_height'],
            c['wrong_frame']) == ('2', '1', '1', '1', '1')
    assert diag[-1].status[0].level == DiagnosticStatus.WARN


def test_a_flood_of_small_steps_is_held_to_the_speed_limit(ros_graph, graph_client):
    """500 valid 0.1 mm steps as fast as they can be sent: every one is judged and counted (none lost),
    and the pusher never moves faster than max_speed (plus the one free step after a pause)."""
    max_speed = 0.02
    _start_sim(ros_graph, 'seed:=4', f'max_speed:={max_speed}', 'max_command_rate_hz:=50.0')
    node = graph_client.node
    pusher, diag = [], []
    node.create_subscription(PoseStamped, '/sim/pusher_pose', pusher.append, RELIABLE)
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, RELIABLE)
    cmd_pub = node.create_publisher(PoseStamped, '/pusher/cmd_pose', QoSProfile(depth=1000,
                                    reliability=ReliabilityPolicy.RELIABLE))
    graph_client.spin_until(lambda: pusher and cmd_pub.get_subscription_count() > 0, 15, 'sim_node')
    start = pusher[-1].pose.position
    direction = -1.0 if start.x > 0 else 1.0

    def command(x):
        msg = PoseStamped()
        msg.header.frame_id = 'world'
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, start.y, 0.045
        msg.pose.orientation.w = 1.0
        cmd_pub.publish(msg)

    # the first command after a reset is free (up to one step from the cell's own target, which may sit
    # a few mm from the measured pose): send it, let it settle, and measure the flood from there
    command(start.x)
    graph_client.spin_for(1.0)
    first = len(pusher)
    for i in range(1, 501):
        command(start.x + direction * 1e-4 * i)
        if i % 50 == 0:
            graph_client.spin_for(0.01)

    def counts():
        return {kv.key: int(kv.value) for kv in diag[-1].status[0].values if kv.value.isdigit()} if diag else {}

    judged = ('accepted', 'too_fast', 'too_frequent', 'step_too_long')
    graph_client.spin_until(lambda: sum(counts().get(k, 0) for k in judged) == 501, 20, 'all 501 commands judged')
    graph_client.spin_for(1.5)
    c = counts()
    assert c['too_fast'] + c['too_frequent'] > 0 and c['accepted'] >= 1, c
    poses = pusher[first:]
    t = np.array([p.header.stamp.sec + p.header.stamp.nanosec * 1e-9 for p in poses])
    x = np.array([p.pose.position.x for p in poses])
    assert len(t) >= 5
    # over the whole flood and between any two frames: at most max_speed · Δt plus the free first step
    for i in range(len(t)):
        for j in range(i + 1, len(t)):
            assert abs(x[j] - x[i]) <= max_speed * (t[j] - t[i]) + 1e-4 + 2e-3, (i, j, x[j] - x[i], t[j] - t[i])


def test_reset_service_samples_a_new_scene(ros_graph, graph_client):
    _start_sim(ros_graph, 'seed:=3', 'num_objects:=2')
    node = graph_client.node
    scenes = []
    node.create_subscription(String, '/sim/scene', lambda m: scenes.append(yaml.safe_load(m.data)), LATCHED)
    graph_client.spin_until(lambda: scenes, 15, 'the latched scene')
    assert scenes[0]['seed'] == 3 and len(scenes[0]['objects']) == 2
    client = node.create_client(Trigger, '/sim/reset')
    assert client.wait_for_service(timeout_sec=10)
    future = client.call_async(Trigger.Request())
    graph_client.spin_until(future.done, 10, 'the reset response')
    assert future.result().success and 'seed 4' in future.result().message
    graph_client.spin_until(lambda: len(scenes) >= 2, 5, 'the new scene')
    assert scenes[-1]['seed'] == 4 and scenes[-1]['objects'] != scenes[0]['objects']


def test_replay_waits_for_a_subscriber_on_each_named_topic(ros_graph, graph_client, tmp_path):
    """--wait-topics: a subscriber on another bag topic does not start the replay; the named topic's
    subscriber, which comes 2 s later, gets every frame. A topic not in the bag is an error."""
    generate(DatagenConfig(out=str(tmp_path / 'data'), num_objects=2, episodes=1, seed=2, width=32, height=32,
                           max_steps=6), progress=False)
    bag = tmp_path / 'data' / 'episode_00000'
    frames = len(load_episode(bag).frames)
    node = graph_client.node
    early, late = [], []
    node.create_subscription(Image, '/cam0/image_raw', early.append, qos_profile_sensor_data)
    replay = ros_graph.start('nerfdyn_sim', 'replay', str(bag), '--wait-for-subscriber', '30',
                             '--wait-topics', '/cam2/image_raw', '--delay', '0.3')
    graph_client.spin_for(2.0)
    assert early == [] and replay.running(), replay.log()
    node.create_subscription(Image, '/cam2/image_raw', late.append, qos_profile_sensor_data)
    graph_client.spin_until(lambda: len(late) >= frames or not replay.running(), 30, 'replay')
    graph_client.spin_for(0.3)
    assert replay.popen.wait(10) == 0, replay.log()
    assert len(late) == frames, (len(late), frames)
    wrong = ros_graph.start('nerfdyn_sim', 'replay', str(bag), '--wait-for-subscriber', '1',
                            '--wait-topics', '/cam9/image_raw')
    assert wrong.popen.wait(30) == 1 and '/cam9/image_raw: not published from this bag' in wrong.log()
    usage = ros_graph.start('nerfdyn_sim', 'replay', str(bag), '--wait-topics', '/cam2/image_raw')
    assert usage.popen.wait(30) == 2 and 'needs --wait-for-subscriber' in usage.log()


def test_replay_publishes_a_bag_with_its_timing(ros_graph, graph_client, tmp_path):
    generate(DatagenConfig(out=str(tmp_path / 'data'), num_objects=2, episodes=1, seed=1, width=32, height=32,
                           max_steps=8), progress=False)
    bag = tmp_path / 'data' / 'episode_00000'
    expected = load_episode(bag)
    node = graph_client.node
    images = []
    node.create_subscription(Image, '/cam2/image_raw', lambda m: images.append((time.monotonic(), m)),
                             qos_profile_sensor_data)
    replay = ros_graph.start('nerfdyn_sim', 'replay', str(bag), '--rate', '2.0', '--wait-for-subscriber', '20',
                             '--delay', '0.5')
    graph_client.spin_until(lambda: len(images) >= len(expected.frames) or not replay.running(), 30, 'replay')
    graph_client.spin_for(0.3)
    assert replay.popen.wait(10) == 0, replay.log()
    assert len(images) == len(expected.frames)
    got = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in images]
    assert got == [f.stamp_ns for f in expected.frames], 'original header stamps'
    np.testing.assert_array_equal(np.frombuffer(bytes(images[3][1].data), np.uint8).reshape(32, 32, 3),
                                  expected.frames[3].images[2])
    span = images[-1][0] - images[0][0]
    bag_span = (expected.frames[-1].stamp_ns - expected.frames[0].stamp_ns) / 1e9
    assert span == pytest.approx(bag_span / 2.0, rel=0.25), 'rate 2.0 plays twice as fast'
