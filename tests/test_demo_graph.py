"""The demo against real ROS 2 messages.

1. ``Monitor`` (the demo's rclpy node) in an isolated graph, fed by a publisher node of this process: what it
   counts, decodes and keeps (fast, no subprocesses).
2. ``Demo`` itself with a stand-in launcher (a shell script): Ctrl-C, the timeout and a graph that dies at
   start-up each stop the launcher with SIGINT and still write the report (fast).
3. ``@pytest.mark.slow``: the whole demo as a process (launcher + sim, mask, model and planner nodes, 64 x 64
   cameras), interrupted with SIGINT once the planner has pushed: the graph stops, the report is written with
   success false and reason 'interrupted', exit code 1, and no node outlives it (several minutes on 2 cores).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray, String

from nerfdyn_bringup import demo, demo_args, demo_monitor, demo_processes
from nerfdyn_common.latents import latents_message
from rosproc import executable

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _image(arr: np.ndarray, encoding: str) -> Image:
    h, w = arr.shape[:2]
    c = 1 if arr.ndim == 2 else arr.shape[2]
    return Image(height=h, width=w, encoding=encoding, step=w * c, data=arr.tobytes())


def _poses(points) -> list[Pose]:
    out = []
    for x, y, z in points:
        p = Pose()
        p.position.x, p.position.y, p.position.z = float(x), float(y), float(z)
        out.append(p)
    return out


def test_monitor_counts_decodes_and_keeps(ros_graph, graph_client):
    node = graph_client.node
    scene_pub = node.create_publisher(String, '/sim/scene', LATCHED)
    plan_pub = node.create_publisher(PathMsg, '/nerfdyn/plan', LATCHED)
    scene = {'stamp_ns': 1, 'seed': 0, 'objects': [{'name': 'blue', 'role': 'object'},
                                                   {'name': 'yellow', 'role': 'object'}], 'pusher': {'name': 'red'}}
    scene_pub.publish(String(data=yaml.safe_dump(scene)))
    plan = PathMsg()
    plan.header.frame_id = 'world'
    for x in (0.0, 0.01, 0.02):
        ps = PoseStamped()
        ps.pose.position.x, ps.pose.position.z = x, 0.045
        plan.poses.append(ps)
    plan_pub.publish(plan)                      # both latched: published before the monitor exists

    monitor = demo_monitor.Monitor(ros_graph.domain_id, 'cam0', time.monotonic)
    try:
        pubs = {
            'img': node.create_publisher(Image, '/cam0/image_raw', qos_profile_sensor_data),
            'img1': node.create_publisher(Image, '/cam1/image_raw', qos_profile_sensor_data),
            'labels': node.create_publisher(Image, '/cam1/object_labels', qos_profile_sensor_data),
            'render': node.create_publisher(Image, '/nerfdyn/render', qos_profile_sensor_data),
            'latents': node.create_publisher(Float32MultiArray, '/nerfdyn/latents', RELIABLE),
            'centers': node.create_publisher(PoseArray, '/nerfdyn/object_centers', RELIABLE),
            'cmd': node.create_publisher(PoseStamped, '/pusher/cmd_pose', RELIABLE),
            'diag': node.create_publisher(DiagnosticArray, '/diagnostics', RELIABLE),
            'gt': node.create_publisher(PoseArray, '/sim/object_poses', RELIABLE),
        }
        rgb = np.random.default_rng(0).integers(0, 255, (16, 24, 3), dtype=np.uint8)
        render = np.full((8, 8, 3), 77, dtype=np.uint8)
        latents = latents_message(np.zeros((2, 4)), ('red', 'blue'))

        def diag(plans: int, planning_s: float) -> DiagnosticArray:
            values = {'state': 'executing', 'reason': 'step 1 of a 5-step plan', 'plans_published': str(plans),
                      'last_planning_s': f'{planning_s:.3f}', 'commands_sent': '1'}
            return DiagnosticArray(status=[
                DiagnosticStatus(name='planner_node', message='executing: ...',
                                 values=[KeyValue(key=k, value=v) for k, v in values.items()]),
                DiagnosticStatus(name='mask_node: cam0', message='ok')])

        def wait(predicate, what: str, timeout: float = 15.0) -> None:
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                if predicate():
                    return
                monitor.spin_once(0.01)
                graph_client.executor.spin_once(timeout_sec=0.01)
            raise AssertionError(f'timed out waiting for {what}')

        # discovery first: publish until every topic has arrived once, then count a known burst
        def publish_all(k: int) -> None:
            pubs['img'].publish(_image(rgb, 'rgb8'))
            pubs['img1'].publish(_image(rgb[..., ::-1].copy(), 'bgr8'))
            pubs['labels'].publish(_image(np.zeros((16, 24), np.uint8), 'mono8'))
            pubs['render'].publish(_image(render, 'rgb8'))
            pubs['latents'].publish(latents)
            pubs['centers'].publish(PoseArray(poses=_poses([[0.0, -0.1, 0.045], [0.05, 0.05, 0.02]])))
            pubs['diag'].publish(diag(1 + k // 3, 2.0 + k // 3))
            pubs['gt'].publish(PoseArray(poses=_poses([[-0.12, 0.1, 0.025], [0.0, 0.0, 0.025]])))

        k = 0
        keys = ['/cam0/image_raw', '/cam1/image_raw', '/cam1/object_labels', '/nerfdyn/render', '/nerfdyn/latents',
                '/nerfdyn/object_centers', '/diagnostics', '/sim/object_poses', '/sim/scene', '/nerfdyn/plan']
        end = time.monotonic() + 20
        while not all(monitor.counter.count(t) for t in keys) and time.monotonic() < end:
            publish_all(k)
            k += 1
            for _ in range(5):
                monitor.spin_once(0.01)
                graph_client.executor.spin_once(timeout_sec=0.01)
        assert all(monitor.counter.count(t) for t in keys), monitor.counter.summary(keys)
        for _ in range(3):
            pubs['cmd'].publish(PoseStamped())
        wait(lambda: monitor.pushes == 3, 'three commands')
        n_diag = monitor.counter.count('/diagnostics')
        for _ in range(4):
            publish_all(k)
            k += 1
        wait(lambda: monitor.counter.count('/diagnostics') == n_diag + 4, 'four more diagnostics')

        assert np.array_equal(monitor.camera_image(), rgb)
        assert np.array_equal(monitor.render_image(), render)
        assert monitor.scene_names == ['blue', 'yellow']
        gt = monitor.ground_truth()
        assert set(gt) == {'blue', 'yellow'} and np.allclose(gt['blue'], [-0.12, 0.1, 0.025])
        assert set(monitor.initial_ground_truth()) == {'blue', 'yellow'}
        assert monitor.plan.shape == (3, 3) and np.isclose(monitor.plan[2, 0], 0.02)
        named = monitor.centers_with_names()
        assert [n for n, _ in named] == ['red', 'blue'] and np.allclose(named[1][1], [0.05, 0.05, 0.02])
        assert monitor.planner_values['state'] == 'executing' and monitor.planner_seen_at is not None
        assert monitor.planning_s[0] == 2.0 and monitor.planning_s == sorted(monitor.planning_s)
        assert monitor.first_push_at is not None
        assert monitor.diag_counter.count('planner_node') == monitor.diag_counter.count('mask_node: cam0') > 0
        assert any('planner executing' in e for e in monitor.events)
        assert any('scene: objects blue, yellow' in e for e in monitor.events)
    finally:
        monitor.close()


FAKE_LAUNCHER = """\
    #!/bin/bash
    # Stands in for the launcher: says it started a node, then waits for SIGINT (exit code 0) or exits with $FAKE_RC.
    echo "[launch] started fake_node (pid $$): fake/fake"
    echo "$@" > "$FAKE_ARGS"
    if [ -n "${FAKE_RC:-}" ]; then echo "[launch] fake_node died"; exit "$FAKE_RC"; fi
    trap 'echo "[launch] received SIGINT: stopping fake_node"; exit 0' INT
    while true; do sleep 0.05; done
    """


@pytest.fixture
def fake_launcher(tmp_path, monkeypatch, ros_graph):
    """``Demo`` with the shell script above as its launcher; the environment it changes is restored after."""
    import nerfdyn_common.processes

    script = tmp_path / 'fake_launch'
    script.write_text(textwrap.dedent(FAKE_LAUNCHER))
    script.chmod(0o755)
    monkeypatch.setattr(nerfdyn_common.processes, 'executable', lambda pkg, exe: str(script))
    for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_HOME'):
        monkeypatch.setenv(key, ros_graph.env[key])
    monkeypatch.setenv('FAKE_ARGS', str(tmp_path / 'fake_args'))

    def run(*argv: str, interrupt_after: float | None = None) -> tuple[int, dict, Path]:
        out = tmp_path / 'report'
        full = ['--out', str(out), '--domain-id', str(ros_graph.domain_id), *argv]
        d = demo.Demo(demo_args.parse_args(full), ['demo', *full])
        if interrupt_after is not None:
            threading.Timer(interrupt_after, os.kill, (os.getpid(), signal.SIGINT)).start()
        rc = d.run()
        assert d.launcher is not None and d.launcher.poll() is not None     # the stand-in is gone
        return rc, json.loads((out / 'report.json').read_text()), out

    return run


def test_ctrl_c_stops_the_launcher_and_still_writes_the_report(fake_launcher, tmp_path):
    t0 = time.monotonic()
    rc, report, out = fake_launcher('--timeout', '60', interrupt_after=2.0)
    assert rc == 1 and time.monotonic() - t0 < 20
    assert report['success'] is False and report['reason'] == 'interrupted' and report['exit_code'] == 1
    assert report['launcher_exit_code'] == 0                    # it got SIGINT and exited cleanly
    log = (out / 'launch.log').read_text()
    assert '[launch] received SIGINT' in log
    args = (tmp_path / 'fake_args').read_text().split()
    assert args[:4] == ['--log-dir', str(out / 'logs'), 'nerfdyn_bringup', 'sim_demo.launch.yaml']
    assert 'image_width:=128' in args and any(a.startswith('task:=') for a in args)
    assert report['options']['domain_id'] == int(os.environ['ROS_DOMAIN_ID'])
    assert report['options']['discovery_range'] == 'LOCALHOST'
    assert report['planner']['state'] is None and report['pushes'] == 0
    assert set(report['task']['goals']) == {'blue', 'yellow'}
    pid = demo_processes.started_processes(log)['fake_node']
    assert not _alive(pid)


def test_timeout_stops_the_graph(fake_launcher):
    rc, report, _ = fake_launcher('--timeout', '1.5')
    assert rc == 1 and report['reason'] == 'timeout after 1.5 s' and report['launcher_exit_code'] == 0


def test_graph_dying_at_startup_is_exit_2(fake_launcher, monkeypatch):
    monkeypatch.setenv('FAKE_RC', '1')
    rc, report, _ = fake_launcher('--timeout', '30')
    assert rc == 2 and report['exit_code'] == 2 and 'start-up' in report['reason']
    assert report['launcher_exit_code'] == 1


def _alive(pid: int) -> bool:
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state not in 'ZX'


@pytest.mark.slow
def test_demo_runs_the_graph_and_ctrl_c_still_writes_the_report(ros_graph, tmp_path):
    out = tmp_path / 'report'
    stdout = tmp_path / 'demo.out'
    cmd = [executable('nerfdyn_bringup', 'demo'), '--out', str(out), '--timeout', '600', '--image-size', '64',
           '--fps', '1', '--domain-id', str(ros_graph.domain_id)]
    with open(stdout, 'wb') as f:
        proc = subprocess.Popen(cmd, env=ros_graph.env, stdout=f, stderr=subprocess.STDOUT, cwd=tmp_path,
                                start_new_session=True)
    try:
        end = time.monotonic() + 480
        while time.monotonic() < end and proc.poll() is None:
            if 'first pusher command' in stdout.read_text(errors='replace'):
                break
            time.sleep(0.5)
        text = stdout.read_text(errors='replace')
        assert proc.poll() is None, f'the demo ended early (rc {proc.returncode}):\n{text}'
        assert 'first pusher command' in text, text
        time.sleep(3.0)
        os.killpg(proc.pid, signal.SIGINT)           # Ctrl-C in a terminal reaches the demo's group
        rc = proc.wait(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = stdout.read_text(errors='replace')
    assert rc == 1, text
    report = json.loads((out / 'report.json').read_text())
    assert report['success'] is False and report['reason'] == 'interrupted', report
    assert report['pushes'] >= 1 and report['planner']['state'] is not None
    assert report['launcher_exit_code'] == 0, (out / 'launch.log').read_text(errors='replace')[-4000:]
    topics = report['topics']
    for t in ('/cam0/image_raw', '/cam3/image_raw', '/cam0/object_labels', '/nerfdyn/latents',
              '/nerfdyn/object_centers', '/nerfdyn/render', '/pusher/cmd_pose', '/diagnostics', '/sim/object_poses'):
        assert topics[t]['count'] > 0, (t, topics)
    assert topics['/cam0/image_raw']['rate_hz'] > 3.0
    assert set(report['final_centers']) == {'blue', 'yellow'}
    assert {'planner_node', 'model_node', 'mask_node', 'sim_node: pusher commands'} <= set(report['diagnostics'])
    assert (out / 'final.png').is_file() and (out / 'demo.gif').is_file()
    assert f'demo: report {out / "report.json"}' in text
    started = demo_processes.started_processes((out / 'launch.log').read_text(errors='replace'))
    assert set(started) == {'sim_node', 'mask_node', 'model_node', 'planner_node'}
    assert not [label for label, pid in started.items() if _alive(pid)]
