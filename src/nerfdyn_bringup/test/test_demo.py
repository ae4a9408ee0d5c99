"""The demo's pure parts: arguments, projection and drawing, frames, counting, the end rules and the report.

No ROS graph and no processes (the real run is tests/test_demo_graph.py)."""

from __future__ import annotations

import json
import math
import random
from pathlib import Path

import numpy as np
import pytest
import yaml

from nerfdyn_bringup import demo_args, demo_frames, demo_processes, demo_report, demo_rules
from nerfdyn_common.calibration import PinholeCamera, parse_calibration
from nerfdyn_common.status import EndReason
from nerfdyn_planner.tasks import GoalRegion, Task, load_task

TASK_FILE = Path(__file__).resolve().parents[2] / 'nerfdyn_planner' / 'config' / 'tasks' / 'two_box_sorting.yaml'


@pytest.fixture(scope='module')
def task() -> Task:
    return load_task(TASK_FILE)


def _top_down(width: int = 128, height: int = 128, f: float = 100.0, z: float = 1.0) -> PinholeCamera:
    """A camera at (0, 0, z) looking straight down: image x = world x, image y = -world y."""
    K = np.array([[f, 0, width / 2 - 0.5], [0, f, height / 2 - 0.5], [0, 0, 1]], dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])      # optical z down, y toward -world y
    T[:3, 3] = [0.0, 0.0, z]
    return PinholeCamera('top', width, height, K, T)


def _sim_rig(size: int):
    from nerfdyn_common.calibration import calibration_dict
    from nerfdyn_sim.cameras import RigConfig, side_view_rig

    return parse_calibration(calibration_dict(side_view_rig(RigConfig(width=size, height=size))))


# ------------------------------------------------------------------------------------------ arguments
def test_parse_args_defaults(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a = demo_args.parse_args([])
    assert a.timeout == 900.0 and a.image_size == 128 and a.camera == 'cam0' and a.fps == 2.0
    assert a.rate == 10.0 and a.hold == 2.0 and a.domain_id is None and a.discovery_range is None
    assert a.task.name == 'two_box_sorting.yaml' and a.task.is_file()
    assert a.out.parent == (tmp_path / 'reports' / 'demo').resolve()
    assert len(a.out.name) == len('20250101-120000') and a.out.name[8] == '-'
    assert a.launch_args == []


def test_parse_args_options(tmp_path):
    a = demo_args.parse_args(['--task', str(TASK_FILE), '--timeout', '60', '--out', str(tmp_path / 'r'), '--image-size',
                         '64', '--camera', 'cam2', '--fps', '4', '--domain-id', '42', '--discovery-range', 'subnet',
                         'seed:=3', 'params_file:=/x.yaml'])
    assert (a.timeout, a.image_size, a.camera, a.fps, a.domain_id) == (60.0, 64, 'cam2', 4.0, 42)
    assert a.discovery_range == 'SUBNET' and a.out == tmp_path / 'r' and a.task == TASK_FILE.resolve()
    assert a.launch_args == ['seed:=3', 'params_file:=/x.yaml']


@pytest.mark.parametrize('argv', [
    ['--timeout', '0'], ['--timeout', 'x'], ['--fps', '-1'], ['--image-size', '0'], ['--domain-id', '300'],
    ['--discovery-range', 'everywhere'], ['seed=3'], ['task:=/t.yaml'], ['image_width:=64'], ['--camera', 'a/b'],
])
def test_parse_args_rejects(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        demo_args.parse_args(argv)
    assert exc.value.code == 2
    assert 'error' in capsys.readouterr().err


def test_choose_domain_id():
    assert demo_processes.choose_domain_id({'ROS_DOMAIN_ID': '7'}, 12) == 12
    assert demo_processes.choose_domain_id({'ROS_DOMAIN_ID': '7'}) == 7
    busy = set(range(1, 60))
    d = demo_processes.choose_domain_id({}, rng=random.Random(0), in_use=lambda x: x in busy)
    assert 60 <= d <= 101
    choose = demo_processes.choose_domain_id
    assert all(1 <= choose({'ROS_DOMAIN_ID': ''}, rng=random.Random(s), in_use=lambda x: False) <= 101
               for s in range(20))
    assert demo_processes.domain_ports(0) == (7400, 7410) and demo_processes.domain_ports(2) == (7900, 7910)


def test_graph_env_and_launch_command(tmp_path):
    env = demo_processes.graph_env({'PATH': '/bin', 'ROS_DOMAIN_ID': '3'}, 17, 'LOCALHOST', tmp_path)
    assert env['ROS_DOMAIN_ID'] == '17' and env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert env['ROS_HOME'] == str(tmp_path) and env['PATH'] == '/bin'
    a = demo_args.parse_args(['--out', str(tmp_path), '--image-size', '96', '--rate', '5', 'seed:=2'])
    cmd = demo_processes.launch_command('/x/launch', a, tmp_path / 'logs')
    assert cmd[:5] == ['/x/launch', '--log-dir', str(tmp_path / 'logs'), 'nerfdyn_bringup', 'sim_demo.launch.yaml']
    assert f'task:={a.task}' in cmd and 'image_width:=96' in cmd and 'image_height:=96' in cmd
    assert 'rate_hz:=5.0' in cmd and cmd[-1] == 'seed:=2'


def test_the_launcher_accepts_the_demo_command(tmp_path):
    """The real launcher resolves the demo's command line (--print: nothing starts) with the demo's values."""
    import subprocess

    from nerfdyn_common.processes import executable

    a = demo_args.parse_args(['--out', str(tmp_path), '--image-size', '96', '--rate', '5', 'seed:=2'])
    cmd = demo_processes.launch_command(executable('nerfdyn_bringup', 'launch'), a, tmp_path / 'logs')
    res = subprocess.run([cmd[0], '--print', *cmd[1:]], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    lines = {line.split()[0].rsplit('/', 1)[-1]: line for line in res.stdout.splitlines() if line.startswith('/')}
    assert set(lines) == {'sim_node', 'mask_node', 'model_node', 'planner_node'}, res.stdout
    sim = lines['sim_node']
    assert '-p image_width:=96' in sim and '-p rate_hz:=5.0' in sim and '-p seed:=2' in sim
    assert f'scene_path:={a.task}' in sim and f'task_path:={a.task}' in lines['planner_node']


def test_started_processes():
    log = ('[launch] logs in /tmp/x\n[launch] started sim_node (pid 101): nerfdyn_sim/sim_node\n'
           '[sim_node] [INFO] started thing (pid 5)\n'
           '[launch] started mask_node (pid 102): nerfdyn_perception/mask_node\n')
    assert demo_processes.started_processes(log) == {'sim_node': 101, 'mask_node': 102}


# ------------------------------------------------------------------------------------------ projection
def test_region_corners():
    c = demo_frames.region_corners(GoalRegion('blue', -0.1, 0.05, 0.02, 0.15))
    assert c.shape == (4, 3) and np.all(c[:, 2] == 0)
    assert {tuple(p[:2]) for p in c} == {(-0.1, 0.05), (0.02, 0.05), (0.02, 0.15), (-0.1, 0.15)}


def test_project_top_down_camera_and_scaling():
    cam = _top_down()
    pts = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 2.0]])
    uv, ok = demo_frames.project_to_display(cam, pts, 128, 128)
    np.testing.assert_allclose(uv[:3], [[63.5, 63.5], [73.5, 63.5], [63.5, 53.5]], atol=1e-9)
    assert ok.tolist() == [True, True, True, False]            # the last point is behind the camera
    # 3x display: pixel-center convention, u' = (u + 0.5) * 3 - 0.5
    uv3, _ = demo_frames.project_to_display(cam, pts[:3], 384, 384)
    np.testing.assert_allclose(uv3, (uv[:3] + 0.5) * 3 - 0.5, atol=1e-9)
    empty, ok0 = demo_frames.project_to_display(cam, np.zeros((0, 3)), 384, 384)
    assert empty.shape == (0, 2) and ok0.shape == (0,)


def test_goal_regions_project_inside_every_sim_view(task):
    calib = _sim_rig(128)
    for cam in calib.cameras:
        for region in task.goals.values():
            uv, ok = demo_frames.project_to_display(cam, demo_frames.region_corners(region), 384, 384)
            assert ok.all() and np.all((uv >= 0) & (uv <= 383)), (cam.name, region, uv)
            # the region's center projects inside the projected quadrilateral
            c, _ = demo_frames.project_to_display(cam, np.array([[*region.center, 0.0]]), 384, 384)
            import cv2

            assert cv2.pointPolygonTest(uv.astype(np.float32).reshape(-1, 1, 2), tuple(map(float, c[0])), False) > 0
    # the 64 px and 128 px calibrations agree once scaled to the same display size, up to the TinyRenderer's
    # half-pixel principal-point offset, which is half a *native* pixel at every size (3 px of a 64 px view here)
    corners = demo_frames.region_corners(task.goals['blue'])
    a, _ = demo_frames.project_to_display(_sim_rig(64).cameras[0], corners, 384, 384)
    b, _ = demo_frames.project_to_display(calib.cameras[0], demo_frames.region_corners(task.goals['blue']), 384, 384)
    np.testing.assert_allclose(a, b, atol=384 / 64 * 0.5)


def test_annotate_camera_draws_regions_plan_and_centers(task):
    cam = _top_down(f=300.0)
    img = np.zeros((384, 384, 3), dtype=np.uint8)
    plan = np.array([[0.0, -0.1, 0.045], [0.0, -0.05, 0.045], [0.05, -0.05, 0.045]])
    demo_frames.annotate_camera(img, cam, task, plan, [('blue', np.array([0.1, -0.1, 0.02]))])

    def px(world):
        uv, ok = demo_frames.project_to_display(cam, np.array([world], dtype=np.float64), 384, 384)
        assert ok[0]
        return round(float(uv[0, 1])), round(float(uv[0, 0]))     # row, column

    blue = demo_frames.object_color('blue')
    yellow = demo_frames.object_color('yellow')
    assert blue != yellow != (255, 255, 255)
    r, c = px([-0.15, 0.06, 0.0])          # a corner of blue's region
    assert tuple(img[r, c]) == blue
    r, c = px([0.15, 0.15, 0.0])           # a corner of yellow's region
    assert tuple(img[r, c]) == yellow
    r, c = px([0.0, -0.075, 0.045])        # on the plan's first segment
    assert tuple(img[r, c]) == (255, 255, 255)
    r, c = px([0.1, -0.1, 0.02])           # the model's blue center: a cross
    assert tuple(img[r, c]) == blue
    r, c = px([0.0, 0.0, 0.0])             # nothing drawn at the table's center
    assert tuple(img[r, c]) == (0, 0, 0)
    # behind the camera or empty: nothing drawn, no error
    img2 = np.zeros((384, 384, 3), dtype=np.uint8)
    demo_frames.annotate_camera(img2, cam, None, np.array([[0.0, 0.0, 5.0]]), [('x', np.array([0.0, 0.0, 5.0]))])
    demo_frames.annotate_camera(img2, cam, None, np.zeros((0, 3)))
    assert not img2.any()
    assert demo_frames.object_color('no-such-color') == (255, 255, 255)


# ------------------------------------------------------------------------------------------ frames
def test_resize_to_height_is_nearest():
    img = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    big = demo_frames.resize_to_height(img, 6)
    assert big.shape == (6, 9, 3)
    assert np.array_equal(big[::3, ::3], img) and np.array_equal(big[2, 2], img[0, 0])


@pytest.mark.parametrize(('camera', 'render', 'expected'), [
    ((128, 128), (128, 128), (384 + demo_frames.CAPTION_HEIGHT, 768, 3)),
    ((64, 64), (128, 128), (384 + demo_frames.CAPTION_HEIGHT, 768, 3)),
    ((120, 160), (128, 128), (384 + demo_frames.CAPTION_HEIGHT, 512 + 384, 3)),
    ((128, 128), (96, 128), (384 + demo_frames.CAPTION_HEIGHT, 384 + 512, 3)),
    ((128, 128), None, (384 + demo_frames.CAPTION_HEIGHT, 768, 3)),
])
def test_compose_frame_sizes(camera, render, expected):
    panel = demo_frames.resize_to_height(np.full((*camera, 3), 90, dtype=np.uint8), 384)
    r = None if render is None else np.full((*render, 3), 200, dtype=np.uint8)
    frame = demo_frames.compose_frame(panel, r, demo_frames.status_text(12.3, 4, 'executing', 1, 2), 384)
    assert frame.shape == expected and frame.dtype == np.uint8
    assert frame[-demo_frames.CAPTION_HEIGHT:].any()                          # the caption has text
    if r is not None:
        assert (frame[200, -5] == 200).all()                           # the render sits on the right
    assert (frame[200, 5] == 90).all()
    # a panel of another height is resized, not rejected
    resized = demo_frames.compose_frame(np.zeros((100, 100, 3), np.uint8), r, 'x', 200)
    assert resized.shape[0] == 200 + demo_frames.CAPTION_HEIGHT


def test_status_text_and_short_state():
    text = demo_frames.status_text(5.04, 3, 'planning', None, 2)
    assert text == 't    5.0 s | pushes 3 | planner planning | in goal ?/2'
    assert demo_frames.status_text(65.0, 0, 'x', 2, 2).endswith('in goal 2/2')
    assert demo_frames.short_state(None) == 'starting'
    assert demo_frames.short_state('done', '') == 'done'
    s = demo_frames.short_state('executing', 'step 3 of a 12-step plan and much more text than fits', 30)
    assert len(s) == 30 and s.endswith('...')


def test_frame_recorder_rate_limit_decimation_and_gif(tmp_path):
    from PIL import Image

    rec = demo_frames.FrameRecorder(fps=2.0, max_frames=8)
    frame = np.zeros((20, 30, 3), dtype=np.uint8)
    t = 0.0
    while t < 10.0:
        if rec.due(t):
            frame[...] = int(t * 10) % 255
            rec.add(t, frame)
        t += 0.1
    assert len(rec.frames) <= 8 and rec.interval > 0.5            # decimated: interval doubled
    times = [ft for ft, _ in rec.frames]
    assert times == sorted(times) and times[0] == 0.0 and times[-1] > 8.0
    assert min(np.diff(times)) >= 0.5 - 1e-9
    n = rec.write_gif(tmp_path / 'a.gif', 100, last=np.full((20, 30, 3), 255, np.uint8))
    assert n == len(rec.frames) + 1
    with Image.open(tmp_path / 'a.gif') as gif:
        assert gif.size == (30, 20) and gif.n_frames >= 2
    assert demo_frames.FrameRecorder(1.0, 10).write_gif(tmp_path / 'none.gif', 100) == 0
    assert not (tmp_path / 'none.gif').exists()
    demo_frames.save_png(tmp_path / 'f.png', frame)
    with Image.open(tmp_path / 'f.png') as png:
        assert png.size == (30, 20)


# ------------------------------------------------------------------------------------------ ground truth
def test_scene_names_and_ground_truth(task):
    from nerfdyn_sim.cell import scene_from_layout

    scene = scene_from_layout(task.initial)
    text = yaml.safe_dump({'stamp_ns': 1, **scene.to_dict()}, sort_keys=False)    # what sim_node publishes
    names = demo_rules.scene_object_names(text)
    assert names == ['blue', 'yellow']
    centers = demo_rules.ground_truth_centers(names, np.array([[0.06, -0.06, 0.025], [-0.07, -0.08, 0.025]]))
    assert set(centers) == {'blue', 'yellow'} and np.allclose(centers['blue'], [0.06, -0.06, 0.025])
    assert demo_rules.goals_inside(task, centers) == {'blue': False, 'yellow': False}
    with pytest.raises(ValueError):
        demo_rules.ground_truth_centers(names, np.zeros((3, 3)))
    with pytest.raises(ValueError):
        demo_rules.scene_object_names('just text')


def test_success_tracker(task):
    tr = demo_rules.SuccessTracker(task)
    solved = {'blue': np.array([-0.12, 0.1, 0.02]), 'yellow': np.array([0.12, 0.1, 0.02])}
    half = {'blue': np.array([-0.12, 0.1, 0.02]), 'yellow': np.array([0.0, 0.0, 0.02])}
    assert tr.inside_count is None and tr.held_for(1.0) == 0.0
    assert not tr.update(1.0, half) and tr.inside_count == 1 and not tr.solved
    assert tr.update(2.0, solved) and tr.solved and tr.held_for(3.5) == 1.5 and tr.inside_count == 2
    assert not tr.update(4.0, half) and tr.held_for(4.0) == 0.0 and tr.first == 2.0
    assert tr.update(5.0, solved) and tr.since == 5.0 and tr.first == 2.0
    assert not tr.update(6.0, {'blue': solved['blue']})             # a missing object is never a success


# ------------------------------------------------------------------------------------------ the end rules
def _decide(**kw):
    base = dict(elapsed=10.0, timeout=900.0, startup_timeout=300.0, hold_s=2.0, solved_for=0.0, solved_now=False,
                planner_ready=True, planner_state='executing', planner_end='none', planner_state_for=1.0,
                launcher_rc=None, interrupted=False)
    base.update(kw)
    return demo_rules.end_decision(**base)


def test_end_decision():
    assert _decide() is None
    assert _decide(solved_now=True, solved_for=1.0) is None
    o = _decide(solved_now=True, solved_for=2.0)
    assert o.success and o.exit_code == 0 and o.reason.startswith('solved')
    o = _decide(interrupted=True, solved_now=True, solved_for=5.0)
    assert (o.success, o.reason, o.exit_code) == (False, 'interrupted', 1)
    assert _decide(elapsed=900.0).reason.startswith('timeout') and _decide(elapsed=900.0).exit_code == 1
    # the planner's 'done' ends the demo; success is the ground truth's
    assert _decide(planner_state='done', planner_state_for=1.0) is None
    o = _decide(planner_state='done', planner_state_for=2.0)
    assert not o.success and o.exit_code == 1 and 'not solved' in o.reason
    o = _decide(planner_state='done', planner_state_for=2.0, solved_now=True, solved_for=0.5)
    assert o.success and o.exit_code == 0
    # a planner stuck on its spent replan budget gave up
    spent = EndReason.REPLAN_BUDGET_SPENT
    assert _decide(planner_state='waiting', planner_end=spent, planner_state_for=5.0) is None
    assert _decide(planner_state='waiting', planner_end=EndReason.NONE, planner_state_for=100.0) is None
    o = _decide(planner_state='waiting', planner_end=spent, planner_state_for=demo_rules.GIVE_UP_AFTER_S)
    assert not o.success and 'gave up' in o.reason
    for end in (EndReason.PUSH_BUDGET_SPENT, EndReason.TIME_BUDGET_SPENT, EndReason.EXECUTION_FAILED):
        o = _decide(planner_state='waiting', planner_end=end, planner_state_for=demo_rules.GIVE_UP_AFTER_S)
        assert not o.success and o.reason == f'the planner gave up ({end.value.replace("_", " ")})'
    # the graph: dies during start-up -> 2, later -> 1
    assert _decide(launcher_rc=2).exit_code == 2
    assert _decide(launcher_rc=1, planner_ready=False).exit_code == 2
    assert _decide(launcher_rc=1).exit_code == 1 and 'died' in _decide(launcher_rc=1).reason
    o = _decide(planner_ready=False, planner_state=None, elapsed=300.0)
    assert o.exit_code == 2 and 'start-up' in o.reason
    assert _decide(planner_ready=False, planner_state=None, elapsed=299.0) is None


# ------------------------------------------------------------------------------------------ counting and report
def test_message_counter():
    c = demo_rules.MessageCounter()
    for k in range(11):
        c.add('/a', 1.0 + 0.1 * k)
    c.add('/b', 3.0)
    assert c.count('/a') == 11 and math.isclose(c.rate('/a'), 10.0) and c.rate('/b') == 0.0 and c.rate('/x') == 0.0
    s = c.summary(['/never'])
    assert s['/a'] == {'count': 11, 'rate_hz': 10.0, 'first_s': 1.0, 'last_s': 2.0}
    assert s['/never'] == {'count': 0, 'rate_hz': 0.0, 'first_s': None, 'last_s': None}
    topics = demo_rules.counted_topics(['cam0', 'cam1', 'cam0'])
    assert topics[:4] == ['/cam0/image_raw', '/cam1/image_raw', '/cam0/object_labels', '/cam1/object_labels']
    assert {'/nerfdyn/latents', '/nerfdyn/object_centers', '/nerfdyn/render', '/nerfdyn/plan', '/pusher/cmd_pose',
            '/diagnostics'} <= set(topics)


def test_planner_summary_types():
    v = {'state': 'executing', 'reason': 'step 2 of a 9-step plan', 'commands_sent': '12', 'replans': '2',
         'last_planning_s': '7.250', 'expansions_per_second': '48.5', 'plans_published': '2', 'last_command': ''}
    s = demo_report.planner_summary(v, [7.5, 7.25])
    assert s['commands_sent'] == 12 and s['replans'] == 2 and s['last_planning_seconds'] == 7.25
    assert s['expansions_per_second'] == 48.5 and s['planning_seconds_total_seen'] == 14.75
    assert s['diagnostics']['last_command'] == '' and s['state'] == 'executing'
    assert demo_report.planner_summary({})['state'] is None


def test_build_report(task, tmp_path):
    counter, diags = demo_rules.MessageCounter(), demo_rules.MessageCounter()
    for k in range(21):
        counter.add('/cam0/image_raw', 0.1 * k)
        counter.add('/nerfdyn/render', 0.5 * k)
        diags.add('planner_node', 1.0 * k)
        diags.add('mask_node: cam0', 1.0 * k)
    final = {'blue': np.array([-0.12, 0.1, 0.02]), 'yellow': np.array([0.12, 0.1, 0.02]),
             'orange': np.array([0.0, 0.0, 0.02])}
    initial = {'blue': np.array([0.06, -0.06, 0.02]), 'yellow': np.array([-0.07, -0.08, 0.02])}
    outcome = demo_rules.Outcome(True, 'solved', 0)
    r = demo_report.build_report(
        outcome=outcome, task=task, task_path=TASK_FILE, elapsed=321.0, solved_at=300.0, first_push_at=60.0,
        planner_ready_at=40.0, pushes=55, planner_values={'state': 'executing', 'replans': '3',
                                                          'last_planning_s': '9.1', 'expansions_per_second': '40.0'},
        planning_s=[9.0, 9.1], topics=counter.summary(demo_rules.counted_topics()), diagnostics=diags.summary(),
        final_centers=final, initial_centers=initial, command=['demo', '--timeout', '600'],
        launch_cmd=['launch', 'nerfdyn_bringup', 'sim_demo.launch.yaml'], launcher_rc=0,
        options={'timeout': 600.0}, files={'gif': 'demo.gif'}, machine=demo_report.machine_info())
    json.dumps(r)                                                       # plain types only
    assert r['success'] is True and r['seconds_to_solve'] == 300.0 and r['seconds_to_solve_from_first_push'] == 240.0
    assert r['pushes'] == 55 and r['planner']['replans'] == 3 and r['planner']['expansions_per_second'] == 40.0
    assert r['task']['name'] == 'two_box_sorting' and set(r['task']['goals']) == {'blue', 'yellow'}
    g = r['task']['goals']['blue']
    assert g['inside'] and g['final_center'] == [-0.12, 0.1] and g['initial_center'] == [0.06, -0.06]
    assert g['distance_to_region_m'] == 0.0
    assert r['final_centers']['orange'] == [0.0, 0.0]
    assert r['topics']['/cam0/image_raw']['rate_hz'] == 10.0 and r['topics']['/nerfdyn/render']['rate_hz'] == 2.0
    assert r['topics']['/pusher/cmd_pose']['count'] == 0
    rates = r['rates_by_node_hz']
    assert rates['sim_node']['/cam0/image_raw'] == 10.0 and rates['model_node']['/nerfdyn/render'] == 2.0
    assert rates['planner_node']['/diagnostics[planner_node]'] == 1.0
    assert rates['mask_node']['/diagnostics[mask_node: cam0]'] == 1.0
    assert r['machine']['cores'] >= 1 and r['command'] == ['demo', '--timeout', '600'] and r['launcher_exit_code'] == 0
    lines = demo_report.summary_lines(r)
    assert lines[0].startswith('demo: SOLVED') and any('blue' in line and 'inside' in line for line in lines)
    # a failure: no time to solve, missing objects reported as not seen
    r2 = demo_report.build_report(
        outcome=demo_rules.Outcome(False, 'timeout after 600 s', 1), task=task, task_path=TASK_FILE, elapsed=600.0,
        solved_at=None, first_push_at=None, planner_ready_at=None, pushes=0, planner_values={}, planning_s=[],
        topics={}, diagnostics={}, final_centers={}, initial_centers={}, command=['demo'], launch_cmd=[],
        launcher_rc=None, options={}, files={}, machine={})
    json.dumps(r2)
    assert r2['success'] is False and r2['seconds_to_solve'] is None and r2['task']['goals']['blue']['inside'] is False
    assert demo_report.summary_lines(r2)[0].startswith('demo: NOT SOLVED (timeout')
