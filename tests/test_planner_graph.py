"""sim_node -> mask_node -> planner_node as real processes over DDS (isolated domain, loopback only).

The scene (sim seed 14, 3 boxes) holds the blue and yellow boxes of the packaged two_box_sorting task, so
the planner runs its default task. Planning budgets are small (48 samples, 1.5 s), so a plan is poor but
comes in seconds; what is checked is the node's contract, not the task's success:

1. commands arrive, and every one (checked on the subscriber side) is finite, inside the workspace, at
   the push height and at most 2 cm from the previous one; sim_node accepts them all; /diagnostics shows
   the planner's states; ``~/enable`` false stops the commands, true resumes them;
2. planner_node killed with SIGKILL mid-task and started again resumes from a fresh observation: its first
   command is within 2 cm of where the sim's pusher is;
3. a camera muted through sim_node's ``muted_cameras`` parameter pauses the planner (diagnostics name the
   camera, no commands); unmuted, it resumes.

The dynamics checkpoint is the shipped one when it exists, else the training run's ``runs/dyn_try``, else
an untrained network made here (its predictions are meaningless but the contract holds).
"""

from __future__ import annotations

import math
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import SetBool

from nerfdyn_common.commands import REJECTION_REASONS
from nerfdyn_common.status import PLANNER_STATUS, PlannerState
from nerfdyn_common.status import PlannerKey as K
from rosproc import executable

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
ROOT = Path(__file__).resolve().parents[1]
SIM_PARAMS = ['rate_hz:=5.0', 'num_objects:=3', 'seed:=14', 'image_width:=64', 'image_height:=64']
PLANNER_PARAMS = ['num_threads:=1', 'max_samples:=48', 'max_seconds:=1.5', 'rrt_batch:=16', 'command_settle_s:=0.3',
                  'observation_timeout_s:=1.5', 'diagnostics_period:=0.5']
HALF = 0.2            # workspace half side (m)
PUSH_HEIGHT = 0.045
STEP = 0.02           # the cell's longest step (m)
EPS = 1e-6


@pytest.fixture(scope='module')
def dynamics_path(tmp_path_factory) -> Path:
    from nerfdyn_model.checkpoint import CheckpointError, default_dynamics_checkpoint, load_dynamics, save_dynamics

    candidates = [default_dynamics_checkpoint('full'), ROOT / 'runs' / 'dyn_try' / 'dynamics.pt']
    for c in candidates:
        try:
            load_dynamics(c)
            return c
        except CheckpointError:
            continue
    import torch

    from nerfdyn_model.dynamics import DynamicsConfig, PropagationNetwork

    torch.manual_seed(0)
    return save_dynamics(tmp_path_factory.mktemp('dyn') / 'dynamics.pt', PropagationNetwork(DynamicsConfig()))


@dataclass
class Command:
    arrival: float          # time.time() when the test received it
    stamp: float            # header stamp, s
    xyz: np.ndarray
    frame: str


@dataclass
class Cell:
    """What the test sees of the graph."""

    commands: list[Command] = field(default_factory=list)
    pusher: list[tuple[float, np.ndarray]] = field(default_factory=list)     # (arrival, xyz)
    planner: list[tuple[float, dict]] = field(default_factory=list)          # (arrival, diagnostic values)
    sim: list[dict] = field(default_factory=list)
    plans: list[PathMsg] = field(default_factory=list)

    def states(self) -> list[str]:
        return [v[K.STATE] for _, v in self.planner]

    def pusher_at(self, t: float) -> np.ndarray:
        """The last pusher pose received before ``t``."""
        return [p for a, p in self.pusher if a <= t][-1]


def _xyz(pose) -> np.ndarray:
    return np.array([pose.position.x, pose.position.y, pose.position.z])


def _watch(client) -> Cell:
    cell = Cell()
    node = client.node

    def on_command(m: PoseStamped) -> None:
        cell.commands.append(Command(time.time(), m.header.stamp.sec + m.header.stamp.nanosec * 1e-9,
                                     _xyz(m.pose), m.header.frame_id))

    def on_diag(arr: DiagnosticArray) -> None:
        for s in arr.status:
            values = {kv.key: kv.value for kv in s.values}
            if s.name == PLANNER_STATUS:
                cell.planner.append((time.time(), {**values, 'message': s.message}))
            elif s.name.startswith('sim_node'):
                cell.sim.append(values)

    node.create_subscription(PoseStamped, '/pusher/cmd_pose', on_command, RELIABLE)
    node.create_subscription(PoseStamped, '/sim/pusher_pose', lambda m: cell.pusher.append((time.time(), _xyz(m.pose))),
                             RELIABLE)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    node.create_subscription(PathMsg, '/nerfdyn/plan', cell.plans.append, LATCHED)
    return cell


def _start_cell(graph):
    sim = graph.start('nerfdyn_sim', 'sim_node', '--ros-args', *[a for p in SIM_PARAMS for a in ('-p', p)])
    mask = graph.start('nerfdyn_perception', 'mask_node')
    graph.wait_for_log(sim, 'cell ready')
    graph.wait_for_log(mask, 'mask_node ready')
    return sim, mask


def _start_planner(graph, dynamics: Path, *extra: str):
    planner = graph.start('nerfdyn_planner', 'planner_node', '--ros-args',
                          *[a for p in (*PLANNER_PARAMS, f'dynamics_path:={dynamics}', *extra) for a in ('-p', p)])
    graph.wait_for_log(planner, 'planner_node ready', timeout=40)
    return planner


def _check_commands(commands: list[Command]) -> None:
    """Every command: frame world, finite, in the workspace, at push height, <= 2 cm from the previous one."""
    previous = None
    for c in commands:
        assert c.frame == 'world' and np.all(np.isfinite(c.xyz)), c
        assert np.all(np.abs(c.xyz[:2]) <= HALF + EPS) and abs(c.xyz[2] - PUSH_HEIGHT) <= EPS, c
        if previous is not None:
            step = math.hypot(*(c.xyz[:2] - previous[:2]))
            assert step <= STEP + EPS, f'step of {step * 100:.2f} cm from {previous} to {c.xyz}'
        previous = c.xyz


def _sim_rejected(cell: Cell) -> int:
    """Commands sim_node rejected so far (its diagnostics: accepted, then one count per reason)."""
    assert cell.sim, 'no sim_node diagnostics'
    return sum(int(v) for k, v in cell.sim[-1].items() if k in REJECTION_REASONS)


def _enable(client, value: bool) -> float:
    response = client.call(SetBool, '/planner_node/enable', SetBool.Request(data=value))
    assert response.success, response.message
    return time.time()


def _latest_planner(cell: Cell) -> dict:
    return cell.planner[-1][1] if cell.planner else {}


def test_planner_commands_are_safe_and_enable_pauses_and_resumes(ros_graph, graph_client, dynamics_path):
    t0 = time.monotonic()
    _start_cell(ros_graph)
    planner = _start_planner(ros_graph, dynamics_path)
    cell = _watch(graph_client)
    graph_client.spin_until(lambda: len(cell.commands) >= 3, 45, 'three pusher commands')
    first = cell.commands[0]
    start = cell.pusher_at(first.arrival)
    assert math.hypot(*(first.xyz[:2] - start[:2])) <= STEP + EPS, (first.xyz, start)
    # a 1.5 s plan can fall between two diagnostics, so the planning phase shows as a published-plan count
    graph_client.spin_until(lambda: PlannerState.EXECUTING in cell.states()
                            and int(_latest_planner(cell).get('plans_published', 0)) >= 1,
                            5, 'diagnostics: executing, with a plan published')
    assert set(cell.states()) <= set(PlannerState), cell.states()
    graph_client.spin_until(lambda: cell.plans, 5, 'a plan on /nerfdyn/plan')
    plan = cell.plans[-1]
    assert plan.header.frame_id == 'world' and len(plan.poses) >= 2
    assert all(abs(p.pose.position.z - PUSH_HEIGHT) < EPS for p in plan.poses)

    # ~/enable false: no command stamped after the response, none arriving a moment later
    off = _enable(graph_client, False)
    graph_client.spin_for(3.0)
    late = [c for c in cell.commands if c.stamp >= off or c.arrival > off + 0.5]
    assert late == [], late
    graph_client.spin_until(lambda: _latest_planner(cell).get(K.STATE) == PlannerState.PAUSED, 3, 'state paused')
    assert _latest_planner(cell)[K.ENABLED] == 'false'

    # ~/enable true: commands again, from where the pusher is
    n = len(cell.commands)
    on = _enable(graph_client, True)
    graph_client.spin_until(lambda: len(cell.commands) >= n + 2, 30, 'commands after ~/enable true')
    resumed = cell.commands[n]
    assert resumed.stamp > on
    assert math.hypot(*(resumed.xyz[:2] - cell.pusher_at(resumed.arrival)[:2])) <= STEP + EPS
    _check_commands(cell.commands)
    graph_client.spin_for(1.2)                      # one more sim_node diagnostics
    assert _sim_rejected(cell) == 0, cell.sim[-1]
    # diagnostics come at 1 Hz: wait for one that counts every command received so far
    received = len(cell.commands)
    graph_client.spin_until(lambda: int(_latest_planner(cell).get('commands_sent', 0)) >= received, 3,
                            'diagnostics counting the commands received')
    values = _latest_planner(cell)
    assert values['enabled'] == 'true'
    assert float(values['last_planning_s']) > 0 and float(values['expansions_per_second']) > 0

    code = planner.stop()                            # SIGINT: the worker thread stops, clean exit
    assert code == 0, f'exit code {code}; log:\n{planner.log()}'
    assert 'Traceback' not in planner.log(), planner.log()
    print(f'test 1: {len(cell.commands)} commands, {time.monotonic() - t0:.1f} s')


def test_planner_killed_mid_task_resumes_from_a_fresh_observation(ros_graph, graph_client, dynamics_path):
    t0 = time.monotonic()
    sim, _ = _start_cell(ros_graph)
    planner = _start_planner(ros_graph, dynamics_path)
    cell = _watch(graph_client)
    graph_client.spin_until(lambda: len(cell.commands) >= 2, 45, 'two pusher commands')
    planner.send_signal(signal.SIGKILL)
    assert planner.popen.wait(10) == -signal.SIGKILL
    killed = time.time()
    n = len(cell.commands)

    planner = _start_planner(ros_graph, dynamics_path)
    # a cold start plus a first plan (up to max_seconds): 40 s was too short once under full-suite load on 2 cores
    try:
        graph_client.spin_until(lambda: len(cell.commands) >= n + 1, 90, 'a command from the restarted planner')
    except AssertionError as e:
        # an intermittent failure under full-suite load: say what the restarted planner was doing
        raise AssertionError(f'{e}; last planner diagnostics: {_latest_planner(cell)}; '
                             f'its log:\n{planner.log()[-6000:]}') from None
    resumed = cell.commands[n]
    assert resumed.stamp > killed
    here = cell.pusher_at(resumed.arrival)
    assert math.hypot(*(resumed.xyz[:2] - here[:2])) <= STEP + EPS, (resumed.xyz, here)
    # Steps are checked within each planner's run: a command the killed planner published as it died can
    # reach this subscriber but not sim_node (reliable delivery needs the dead writer to resend), so the
    # restarted planner rightly steps from where the pusher is, not from that command.
    _check_commands(cell.commands[:n])
    _check_commands(cell.commands[n:])
    graph_client.spin_for(1.2)
    assert _sim_rejected(cell) == 0, cell.sim[-1]
    assert sim.running() and planner.running()
    print(f'test 2: {len(cell.commands)} commands, {time.monotonic() - t0:.1f} s')


def test_a_muted_camera_pauses_the_planner_until_it_returns(ros_graph, graph_client, dynamics_path):
    t0 = time.monotonic()
    _start_cell(ros_graph)
    _start_planner(ros_graph, dynamics_path)
    cell = _watch(graph_client)
    graph_client.spin_until(lambda: len(cell.commands) >= 1, 45, 'a pusher command')

    results = graph_client.set_parameters('/sim_node', {'muted_cameras': ['cam2']})
    assert results[0].successful, results[0].reason
    muted = time.time()

    def paused_on_cam2() -> bool:
        v = _latest_planner(cell)
        return v.get(K.STATE) == PlannerState.PAUSED and v.get(K.ENABLED) == 'true' and int(v[K.INPUT_PAUSES]) >= 1

    graph_client.spin_until(paused_on_cam2, 10, 'planner paused for its inputs')
    paused = time.time()
    # the reason is for people: it names the silent camera (checked as wording, not used for the decision)
    assert 'camera cam2 silent for' in _latest_planner(cell)[K.REASON]
    graph_client.spin_for(2.5)
    assert paused_on_cam2()
    # at most the cycle in flight when the camera went silent ends in a command; none after the pause
    assert len([c for c in cell.commands if c.stamp > muted]) <= 1
    assert [c for c in cell.commands if c.stamp > paused] == []

    n = len(cell.commands)
    results = graph_client.set_parameters('/sim_node', {'muted_cameras': (Parameter.Type.STRING_ARRAY, [])})
    assert results[0].successful, results[0].reason
    graph_client.spin_until(lambda: len(cell.commands) >= n + 1, 30, 'commands after unmuting')
    assert any(s != PlannerState.PAUSED for s in cell.states()[-3:])
    resumed = cell.commands[n]
    assert math.hypot(*(resumed.xyz[:2] - cell.pusher_at(resumed.arrival)[:2])) <= STEP + EPS
    _check_commands(cell.commands)
    assert _sim_rejected(cell) == 0, cell.sim[-1]
    print(f'test 3: {len(cell.commands)} commands, {time.monotonic() - t0:.1f} s')


def test_planner_node_exits_with_a_clear_message_on_bad_parameters(ros_graph):
    exe = executable('nerfdyn_planner', 'planner_node')
    for args, expected in [(['-p', 'max_step:=0.05'], 'max_step'),
                           (['-p', 'workspace_min:=[0.0]'], 'workspace_min'),
                           (['-p', 'task_path:=/nonexistent/task.yaml'], '/nonexistent/task.yaml'),
                           (['-p', 'goal_margin:=0.01', '-p', 'hold_margin:=0.02'], 'hold_margin'),
                           (['-p', 'box_order:=random'], 'box_order'),
                           (['-p', 'bf16:=maybe'], 'bf16 must be one of'),
                           (['-p', 'dynamics_path:=/nonexistent/dynamics.pt'], 'no such checkpoint')]:
        proc = subprocess.run([exe, '--ros-args', *args], env=ros_graph.env, capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 2, (args, proc.stdout, proc.stderr)
        assert expected in proc.stderr, (args, proc.stderr)
    proc = subprocess.run([exe, '--help'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and 'observation_timeout_s' in proc.stdout and '--ros-args' in proc.stdout


def _rss_mb(pid: int) -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return 0.0


ROGUE_BUDGET_S = 2.0
ROGUE_S = 12.0


def test_rogue_labels_are_rejected_and_planning_keeps_its_budget(ros_graph, graph_client, dynamics_path):
    """Random 0-255 label images with the real stamps on /cam0/object_labels (issue 20.2): model_node and the
    planner reject them on arrival, plans keep their time budget (+10 %), commands go on, memory stays put.
    Also planner_node's /nerfdyn/markers (issue 20.5): frame world, the task's goal regions, the plan, the
    centers and the last command; ``record --markers`` records them."""
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image
    from std_msgs.msg import Float32MultiArray
    from visualization_msgs.msg import MarkerArray

    _start_cell(ros_graph)
    model = ros_graph.start('nerfdyn_model', 'model_node', '--ros-args', '-p', 'num_threads:=1',
                            '-p', 'render_enabled:=false', '-p', 'diagnostics_period:=0.5')
    planner = _start_planner(ros_graph, dynamics_path, 'max_samples:=100000', f'max_seconds:={ROGUE_BUDGET_S}')
    ros_graph.wait_for_log(model, 'model_node ready', timeout=40)
    bag = ros_graph.tmp / 'markers_bag'
    record = ros_graph.start('nerfdyn_sim', 'record', '--out', str(bag), '--markers', '--topics', '/sim/pusher_pose')
    cell = _watch(graph_client)
    node = graph_client.node
    markers: list[MarkerArray] = []
    node.create_subscription(MarkerArray, '/nerfdyn/markers', markers.append, RELIABLE)
    model_status: list[dict] = []
    node.create_subscription(DiagnosticArray, '/diagnostics', lambda arr: model_status.extend(
        {kv.key: kv.value for kv in s.values} for s in arr.status if s.name == 'model_node'), 10)
    latents: list[float] = []
    node.create_subscription(Float32MultiArray, '/nerfdyn/latents', lambda m: latents.append(time.monotonic()),
                             RELIABLE)
    rss: dict[str, list[float]] = {'planner': [], 'model': []}

    def sample() -> None:
        rss['planner'].append(_rss_mb(planner.pid))
        rss['model'].append(_rss_mb(model.pid))

    graph_client.spin_until(lambda: len(cell.commands) >= 2, 60, 'two pusher commands before the rogue publisher')
    for _ in range(4):
        sample()
        graph_client.spin_for(0.25)
    baseline = {k: max(v) for k, v in rss.items()}
    rng = np.random.default_rng(0)
    rogue = node.create_publisher(Image, '/cam0/object_labels', qos_profile_sensor_data)
    sent = [0]

    def on_image(m: Image) -> None:   # the real image's header: the rogue labels pair with it
        data = rng.integers(0, 256, m.height * m.width, dtype=np.uint8).tobytes()
        rogue.publish(Image(header=m.header, height=m.height, width=m.width, encoding='mono8', step=m.width,
                            data=data))
        sent[0] += 1

    node.create_subscription(Image, '/cam0/image_raw', on_image, qos_profile_sensor_data)
    commands0, n_latents0, n_diag0 = len(cell.commands), len(latents), len(cell.planner)
    end = time.monotonic() + ROGUE_S
    while time.monotonic() < end:
        sample()
        graph_client.spin_for(0.25)
    rogue_diag = [v for _, v in cell.planner[n_diag0:]]
    planning = [float(v['last_planning_s']) for v in rogue_diag]
    cycles = [float(v['last_cycle_s']) for v in rogue_diag]
    peak = {k: max(v) for k, v in rss.items()}
    print(f'rogue labels: {sent[0]} sent; planner last_planning_s max {max(planning):.2f} s, last_cycle_s max '
          f'{max(cycles):.2f} s (budget {ROGUE_BUDGET_S} s); commands {len(cell.commands) - commands0}, encodings '
          f'{len(latents) - n_latents0} during {ROGUE_S:g} s; RSS MB baseline {baseline} peak {peak}')
    last = rogue_diag[-1]
    assert sent[0] > 20 and int(last['rejected_inputs_label_values']) > 0, last
    # the search checks its clock between batches: one batch (~0.25 s on a loaded CPU) may overrun it; a cycle
    # adds the encoding and the MPC's sampling (~1-2 s on a loaded 2-core machine)
    assert max(planning) <= 1.1 * ROGUE_BUDGET_S + 0.25 and max(cycles) <= 1.1 * ROGUE_BUDGET_S + 2.0, (planning,
                                                                                                      cycles)
    assert len(cell.commands) > commands0 and len(latents) > n_latents0   # the real labels still get through
    m = model_status[-1]
    assert int(m['errors_label_values']) > 0 and m['errors_encode_failed'] == '0' and m['errors_no_objects'] == '0', m
    assert all(peak[k] <= baseline[k] + 150.0 for k in peak), (baseline, peak)
    _check_commands(cell.commands)
    _check_markers(markers, cell)
    for proc in (planner, model, record):
        assert proc.stop() == 0 and 'Traceback' not in proc.log(), proc.log()
    from nerfdyn_common.dataset import iter_messages

    assert any(m.topic == '/nerfdyn/markers' for m in iter_messages(bag)), record.log()


def _check_markers(arrays: list, cell: Cell) -> None:
    from visualization_msgs.msg import Marker

    from nerfdyn_planner.tasks import load_task

    assert arrays, 'no /nerfdyn/markers'
    task = load_task(ROOT / 'src' / 'nerfdyn_planner' / 'config' / 'tasks' / 'two_box_sorting.yaml')
    last = arrays[-1]
    assert last.markers[0].action == Marker.DELETEALL
    by_ns: dict[str, list] = {}
    for m in last.markers[1:]:
        assert m.header.frame_id == 'world' and m.action == Marker.ADD, m
        by_ns.setdefault(m.ns, []).append(m)
    assert set(by_ns) >= {'goals', 'centers', 'center_labels', 'command'}, set(by_ns)
    assert any(a for a in arrays if any(m.ns == 'plan' and len(m.points) >= 2 for m in a.markers))
    goals = sorted((round(m.pose.position.x, 4), round(m.pose.position.y, 4)) for m in by_ns['goals'])
    expected = sorted((round((g.xmin + g.xmax) / 2, 4), round((g.ymin + g.ymax) / 2, 4)) for g in task.goals.values())
    assert goals == expected
    names = {m.text for m in by_ns['center_labels']}
    assert set(task.goals) <= names, names
    assert all(max(abs(m.pose.position.x), abs(m.pose.position.y)) <= HALF + 0.05 for m in by_ns['centers'])
    command = by_ns['command'][0].pose.position
    assert any(np.allclose([command.x, command.y, command.z], c.xyz, atol=1e-9) for c in cell.commands[-5:])
