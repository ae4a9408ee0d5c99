"""``planner_node``: LS-RRT + MPC on the live camera streams, publishing pusher pose commands.

Subscribes, like model_node (``nerfdyn_perception.observation_subscriber.ObservationSubscriber``), every
calibrated camera's ``image_topic`` and its labels ``/<camera>/object_labels`` (mask_node), sensor-data
QoS, paired by stamp into one observation; and the measured pusher pose ``pusher_pose_topic``
(geometry_msgs/PoseStamped, frame ``world``, reliable; ``/sim/pusher_pose`` in simulation, the robot
bridge's on a real cell). A worker thread runs ``PlanningSession.cycle`` (encode → MPC, LS-RRT when it
must replan → safety envelope) on the newest observation stamped later than the last command +
``command_settle_s``; older ones are dropped. The rules (anchoring on the measured pose, pausing, done)
are in ``nerfdyn_planner.planner_logic``. Publishes:

``/pusher/cmd_pose`` (geometry_msgs/PoseStamped, frame ``world``, reliable, depth 10 — what sim_node subscribes)
    Only commands that passed the session's safety envelope: inside the workspace, at the push height,
    at most ``max_step`` from the previous one (or from the measured pusher before the first), from an
    observation at most ``max_observation_age_s`` old.
``/nerfdyn/plan`` (nav_msgs/Path, frame ``world``, reliable, transient local, depth 1)
    The predicted pusher path of every new plan, stamped with the observation it was planned from.
``/nerfdyn/markers`` (visualization_msgs/MarkerArray, frame ``world``, reliable, depth 1)
    After every planning cycle: goal regions, the current plan's pusher path, the object centers the
    cycle planned from and the last pusher command (``nerfdyn_planner.markers``), for RViz and Foxglove.
``/diagnostics`` (diagnostic_msgs/DiagnosticArray, reliable)
    Status ``planner_node`` every ``diagnostics_period`` s and on every state change: state (planning,
    executing, done, paused, waiting) and its reason as the message, commands sent, envelope rejections
    by reason, replans, last planning seconds, expansions per second, dropped observations, rejected images
    and label images by reason (``rejected_inputs_<reason>``: label values outside the object table or
    speckle never reach the model), ``time_jumps`` (time went back: a looped bag; the loop plans afresh), ...

Service ``~/enable`` (std_srvs/SetBool): true starts or resumes (fresh plan from the next observation),
false pauses (no more commands; a cycle in flight is aborted or its result dropped). ``autostart``
decides the initial state. No complete observation for ``observation_timeout_s`` pauses too (the reason
names the silent camera); when observations return, planning starts afresh. Done (the model sees every
goal object in its region) stops sending until ``~/enable`` true.

A bad parameter, checkpoint, task, object table or calibration stops the node at start-up with a message
and exit code 2. If the calibration file does not exist yet (sim_node writes it), the node waits for it
and then logs ``planner_node ready: ...``.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from std_msgs.msg import Header
from std_srvs.srv import SetBool
from visualization_msgs.msg import MarkerArray

from nerfdyn_common import cell
from nerfdyn_common import node_kit as kit
from nerfdyn_common.calibration import Calibration, PinholeCamera, default_calibration_path
from nerfdyn_common.node_kit import floats, ints
from nerfdyn_common.node_runner import StartupError, guarded_publisher, is_shutdown_error, run_node
from nerfdyn_common.status import PLANNER_STATUS
from nerfdyn_common.topics import (
    CMD_POSE_TOPIC,
    LABELS_TOPIC,
    LATCHED,
    MARKERS_TOPIC,
    PLAN_TOPIC,
    PUSHER_POSE_TOPIC,
    RELIABLE,
    qos_profile,
)
from nerfdyn_model.checkpoint import CheckpointError, default_checkpoint, default_dynamics_checkpoint
from nerfdyn_model.world_model import WorldModel, resolve_bf16, torch_device
from nerfdyn_perception.image_codec import REASONS, ImageRejected
from nerfdyn_perception.masks import LABEL_REASONS, TableError, load_object_table
from nerfdyn_perception.observation_subscriber import ObservationSubscriber, SubscriberError
from nerfdyn_planner.markers import planner_markers
from nerfdyn_planner.mpc import MPCConfig
from nerfdyn_planner.planner_logic import (
    CycleAborted,
    InterruptibleModel,
    PlannerLoop,
    settings_from_parameters,
    silence_reason,
    task_problems,
)
from nerfdyn_planner.rrt import RRTConfig
from nerfdyn_planner.session import GOAL_MARGIN, HOLD_MARGIN, PlanningSession, check_margins
from nerfdyn_planner.tasks import DEFAULT_TASK, TaskError, check_box_order, default_task_path, load_task

RELIABLE_QOS = qos_profile(RELIABLE)
MARKERS_QOS = qos_profile(RELIABLE, reliable_depth=1)   # only the newest matters
LATCHED_QOS = qos_profile(LATCHED)
CMD_TOPIC = CMD_POSE_TOPIC
TICK_S = 0.1               # input checks and state-change diagnostics
WORKER_POLL_S = 0.1
WORKER_JOIN_S = 10.0


# name: (default, description, descriptor constraints); all read-only
PARAMETERS: dict[str, tuple] = {
    'checkpoint_path': ('', "autoencoder checkpoint.pt ('' = the one nerfdyn_model ships, models/default)", {}),
    'dynamics_path': ('', "dynamics checkpoint ('' = the shipped full model, models/default/dynamics_full.pt)", {}),
    'calibration_path': ('', 'calibration YAML (default $ROS_HOME/nerfdyn/calibration.yaml); cameras, image '
                             'topics and projections come from it', {}),
    'object_table_path': ('', "object table YAML, the one mask_node uses ('' = the packaged sim table)", {}),
    'task_path': ('', f"box-sorting task YAML ('' = the packaged config/tasks/{DEFAULT_TASK})", {}),
    'autostart': (True, 'plan and send commands from the start (false: wait for ~/enable true)', {}),
    'labels_topic': (LABELS_TOPIC, 'label topic per camera (mask_node output); {camera} = calibration '
                                           'camera name', {}),
    'pusher_pose_topic': (PUSHER_POSE_TOPIC, 'measured pusher pose, geometry_msgs/PoseStamped in frame world '
                                              "(sim_node's, or the robot bridge's on a real cell)", {}),
    'sync_slop_s': (0.01, 'largest stamp spread (s) of the images and labels paired into one observation',
                    floats(0.0, 1.0)),
    'max_samples': (3000, 'LS-RRT budget: tree size per plan', ints(1, 1_000_000)),
    'max_seconds': (30.0, 'LS-RRT budget: seconds per plan', floats(0.01, 3600.0)),
    'rrt_batch': (16, 'LS-RRT expansions per batched model call', ints(1, 4096)),
    'seed': (0, 'LS-RRT random seed', ints(0, 2**31 - 1)),
    'steer': (RRTConfig.steer, 'LS-RRT: probability that an action is steered (around, behind and through the '
                               'object a target pushes) instead of random (0 = the paper)', floats(0.0, 1.0)),
    'contact_tolerance': (RRTConfig.contact_tolerance, "LS-RRT steering: a pusher at an object's back within this "
                                                       '(m) of the push line keeps pushing, aimed back onto the line '
                                                       '(0 = it backs off to re-align)', floats(0.0, 0.1)),
    'push_rollouts': (RRTConfig.push_rollouts, 'LS-RRT: greedy push sequences (each object in turn pushed into its '
                                               'region, in several orders and aim points) rolled out in the model '
                                               'before the search; the best seeds the tree (0 = the paper)',
                      ints(0, 256)),
    'push_rollout_steps': (RRTConfig.push_rollout_steps, 'LS-RRT: the longest greedy push sequence, in steps per '
                                                         'object to push', ints(1, 10_000)),
    'border_drift': (RRTConfig.border_drift, "LS-RRT: keep a child whose border violation grows no more than its "
                                             "parent's zero-action child's (the model's drift of resting boxes, "
                                             'which no action causes)', {}),
    'stuck_pushed_only': (RRTConfig.stuck_pushed_only, 'LS-RRT: a search that cannot leave its root (every child '
                                                       "pruned) searches again with the dynamics' pushed_only rule "
                                                       '(a box moves only through contacts from the pusher)', {}),
    'border_slack': (RRTConfig.border_slack, 'LS-RRT: with objects observed past the border margin, plans may '
                                             'take them this much (m, summed) further out, the model\'s jitter '
                                             '(0 = never further than the parent node; 5 mm pushed boxes off the '
                                             'table)', floats(0.0, 0.05)),
    'moving_margin': (RRTConfig.moving_margin, 'LS-RRT: an object a step moves is kept this much (m) further from '
                                               'the border than the 4 cm border margin (a pushed box slides on '
                                               'past where the model stops it; 0 = off)', floats(0.0, 0.1)),
    'push_detour': (RRTConfig.push_detour, 'LS-RRT: push rollouts take a box round another lying across its '
                                           'straight line to its goal instead of shoving that one on', {}),
    'chain_guard': (RRTConfig.chain_guard, 'LS-RRT: a step may not bring a box that another box shoves into '
                                           'the 4 cm border band, had the pushes gone on fully through their '
                                           'contacts, summed along the plan (the full model under-predicts '
                                           'such chains)', {}),
    'placed_guard': (RRTConfig.placed_guard, 'LS-RRT: a step may not take a box out of its goal region by '
                                             'shoving it with another box further than the model predicts '
                                             '(the summed shoves of chain_guard; the full model knocks placed '
                                             'boxes out so)', {}),
    'shortcut': (RRTConfig.shortcut, "LS-RRT: straighten the plan's free-space pusher moves, checked with the "
                                     'model', {}),
    'reuse_plan': (MPCConfig.reuse_plan, 'a replan first tries the rest of the old plan from the new observation '
                                         '(kept if the model says it still solves the task; else the search grows '
                                         'on from it)', {}),
    'goal_margin': (GOAL_MARGIN, 'plan for goal regions shrunk by this much (m) on each side: the model\'s centers are '
                          '~1 cm off, and a box pushed just inside a region may be just outside', floats(0.0, 0.1)),
    'hold_margin': (HOLD_MARGIN, 'while another object is out, one the model already has this far (m) inside its '
                                 'region counts as placed (its region shrunk by this, not goal_margin); at most '
                                 'goal_margin', floats(0.0, 0.1)),
    'box_order': ('together', "which boxes a plan is for: 'together' (all at once, the paper's LS-RRT) or "
                              "'nearest_first' (one at a time, the one nearest its region first, the boxes already "
                              'placed held where they are)', {}),
    'place_pusher': (True, 'put the pusher node where the robot has it (its last reached command or measured pose), '
                           'not where the images put it (they are off by up to 2 cm when boxes occlude it)', {}),
    'replan_threshold': (0.025, 'replan when an observed center is this far (m) from where the plan expected it',
                         floats(1e-4, 1.0)),
    'border_replan': (MPCConfig.border_replan, 'replan as soon as an object has come this much (m) further into '
                                               'the 4 cm border band than the plan expected: a box sliding toward '
                                               'the edge is caught while the pusher has room behind it (0 = off)',
                      floats(0.0, 0.1)),
    'max_replans': (20, 'plans per task before giving up (end_reason replan_budget_spent)', ints(1, 1_000_000)),
    'plans_per_box': (0, 'plans per box the task places, at least max_replans (0 = max_replans alone)',
                      ints(0, 1_000_000)),
    'max_failed_executions': (0, "give up once a plan failed to execute this many times, the paper's criterion is "
                                 '10 (end_reason execution_failed; 0 = no limit)', ints(0, 1_000_000)),
    'max_pushes': (0, 'pusher commands per task before giving up (end_reason push_budget_spent; 0 = no limit)',
                   ints(0, 100_000_000)),
    'pushes_per_box': (0, 'pusher commands per box the task places, at least max_pushes when that is > 0 '
                          '(0 = max_pushes alone)',
                       ints(0, 1_000_000)),
    'max_task_seconds': (0.0, 'wall time per task from its first cycle before giving up (end_reason '
                              'time_budget_spent; 0 = no limit)', floats(0.0, 1e7)),
    'task_seconds_per_box': (0.0, 'wall time per box the task places, at least max_task_seconds when that is '
                                  '> 0 (0 = max_task_seconds alone)', floats(0.0, 1e6)),
    'max_observation_age_s': (5.0, 'no command from an observation older than this (s)', floats(0.0, 60.0)),
    'command_settle_s': (0.4, 'an observation stamped less than this (s) after the last command does not show its '
                              'effect yet and is dropped', floats(0.0, 60.0)),
    'observation_timeout_s': (2.0, 'pause when no complete observation came for this long (s)',
                              floats(0.01, 3600.0)),
    'pusher_tolerance': (0.005, 're-anchor and replan when the settled measured pusher is farther than this (m) '
                                'from the last command (it was not executed)', floats(0.0, 1.0)),
    'workspace_min': (list(cell.WORKSPACE_XY[0]), 'safety envelope: lower (x, y) corner of the workspace, m, world '
                                                  'frame', {}),
    'workspace_max': (list(cell.WORKSPACE_XY[1]), 'safety envelope: upper (x, y) corner of the workspace, m, world '
                                                  'frame', {}),
    'workspace_margin': (0.0, 'safety envelope: commands stay this far (m) inside the workspace', floats(0.0, 1.0)),
    'push_height': (cell.PUSH_HEIGHT, 'safety envelope: z of every command (pusher center), m', floats(0.0, 1.0)),
    'max_step': (cell.PLANNER_MAX_STEP, "safety envelope: longest move (m) between commands; also the LS-RRT step. "
                                        "Below the cell's 2 cm (nerfdyn_common.cell.PLANNER_STEP_MARGIN) so that a "
                                        "step from a measured pose is never over 2 cm from the cell's last target",
                 floats(1e-4, cell.MAX_STEP)),
    'max_speed': (0.2, 'safety envelope: fastest commanded pusher motion (m/s); a command that would go faster '
                       "is held until it may go. Below the cell's 0.25 m/s limit", floats(1e-3, 2.0)),
    'max_command_rate_hz': (20.0, 'safety envelope: most pusher commands per second', floats(0.1, 1000.0)),
    'time_jump_tolerance_s': (1.0, 'header stamps this much (s) older than the newest seen, or the clock going '
                                   'back by this much, are a jump back in time (a looped bag): the synchronizer '
                                   'and the loop start afresh, counted as time_jumps', floats(0.001, 3600.0)),
    'device': ('cpu', "torch device of the model: 'cpu', 'cuda' or 'cuda:N'", {}),
    'num_threads': (0, 'torch CPU threads (0 = torch default)', ints(0, 256)),
    'bf16': ('off', "the GNN and the occupancy decoding in bf16: 'off', 'on', or 'auto' (on where the device "
                    'computes bf16 natively: AVX512-BF16 or AMX CPUs, CUDA); ~1.4x the expansions/s with 4 boxes on '
                    'an AVX512-BF16 CPU, plans differ from fp32 by millimeters', {}),
    'diagnostics_period': (1.0, 'seconds between /diagnostics reports (and one at every state change)',
                           floats(0.05, 60.0)),
    'warn_period': (5.0, 'at most one warning per reason in this many seconds', floats(0.0, 3600.0)),
}


def _stamp(seconds: float) -> Time:
    ns = round(seconds * 1e9)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class PlannerNode(Node):
    """Thin adapter around ``PlanningSession`` and ``PlannerLoop``; see the module docstring."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__('planner_node', **node_kwargs)
        p = kit.declare_parameters(self, PARAMETERS)
        try:
            self.settings = settings_from_parameters(p)
        except ValueError as exc:
            raise StartupError(str(exc)) from None
        try:                                # before the checkpoints load: a bad parameter fails at once
            check_margins(float(p['goal_margin']), float(p['hold_margin']))
        except ValueError as exc:
            raise StartupError(f'parameters goal_margin, hold_margin: {exc}') from None
        try:
            check_box_order(p['box_order'])
        except ValueError as exc:
            raise StartupError(f'parameter {exc}') from None
        self.calibration_path = Path(p['calibration_path'] or default_calibration_path())
        self.labels_topic = p['labels_topic']
        self.slop_ns = round(p['sync_slop_s'] * 1e9)
        self.jump_tolerance_ns = round(p['time_jump_tolerance_s'] * 1e9)
        self.diagnostics_period = p['diagnostics_period']
        self.frame_id = self.settings.envelope.frame_id
        self._warn = kit.Warnings(self, p['warn_period'])
        with kit.startup_errors(ValueError, prefix='parameter device: '):
            device = torch_device(p['device'], p['num_threads'])
        with kit.startup_errors(ValueError, prefix='parameter '):
            bf16 = resolve_bf16(p['bf16'], device)
        with kit.startup_errors(TableError):
            self.table = load_object_table(p['object_table_path'] or None)
        self.task_path = Path(p['task_path']) if p['task_path'] else default_task_path()
        try:
            self.task = load_task(self.task_path)
        except (TaskError, OSError) as exc:
            raise StartupError(f'task {self.task_path}: {exc}') from exc
        problems = task_problems(list(self.task.goals), self.table.names, self.table.roles)
        if problems:
            raise StartupError(f'task {self.task_path}: ' + '; '.join(problems))
        try:
            self.checkpoint_path = Path(p['checkpoint_path']) if p['checkpoint_path'] else default_checkpoint()
            self.dynamics_path = Path(p['dynamics_path']) if p['dynamics_path'] else default_dynamics_checkpoint('full')
            world_model = WorldModel.load(self.checkpoint_path, self.dynamics_path, variant='full', device=device,
                                          bf16=bf16)
        except CheckpointError as exc:
            raise StartupError(f'checkpoint: {exc}') from exc
        if world_model.dyn.cfg.latent_dim != world_model.cfg.latent_dim:
            raise StartupError(f'dynamics {self.dynamics_path} has {world_model.dyn.cfg.latent_dim}-d latents, the '
                               f'autoencoder {self.checkpoint_path} {world_model.cfg.latent_dim}-d')
        if world_model.pairing_warning:
            self.get_logger().warn(world_model.pairing_warning)
        self.model = InterruptibleModel(world_model)
        s = self.settings
        self.session = PlanningSession(self.model, self.task, self.table.names, s.rrt, s.mpc, s.envelope,
                                       goal_margin=float(p['goal_margin']), hold_margin=float(p['hold_margin']),
                                       place_pusher=bool(p['place_pusher']), budget=s.budget,
                                       box_order=p['box_order'])
        self.get_logger().info(f'task budget: {self.session.budget.describe()} for {len(self.task.goals)} boxes')
        self.get_logger().info(f"model on {device}, {'bf16' if bf16 else 'fp32'} planning (bf16: {p['bf16']})")
        self.loop = PlannerLoop(self.session, s.loop, enabled=p['autostart'], now_s=self._now_s, model=self.model,
                                warn=self.get_logger().warn,
                                reason=f'waiting for the calibration file {self.calibration_path}')

        # guarded: the worker thread or a callback still running while rclpy shuts down publishes nothing
        self._cmd_pub = guarded_publisher(self, PoseStamped, CMD_TOPIC, RELIABLE_QOS)
        self._plan_pub = guarded_publisher(self, PathMsg, PLAN_TOPIC, LATCHED_QOS)
        self._diagnostics = kit.DiagnosticsPublisher(self)
        self._markers_pub = guarded_publisher(self, MarkerArray, MARKERS_TOPIC, MARKERS_QOS)
        self._colors = {e.name: e.rgb for e in self.table.entries}
        self.pusher_pose_topic = p['pusher_pose_topic']
        try:
            self.create_subscription(PoseStamped, self.pusher_pose_topic, self._on_pusher_pose, RELIABLE_QOS)
        except InvalidTopicNameException as exc:
            raise StartupError(f'parameter pusher_pose_topic {self.pusher_pose_topic!r}: {exc}') from exc
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.observations: ObservationSubscriber | None = None
        self._published_version = -1
        self._last_diag = -math.inf
        self.create_timer(TICK_S, self._tick)
        kit.CalibrationWaiter(self, self.calibration_path, self._set_up, self._warn)
        self._worker = threading.Thread(target=self._work, name='planner_worker', daemon=True)
        self._worker.start()

    # ------------------------------------------------------------------ set-up
    def _set_up(self, calibration: Calibration) -> None:
        try:
            self.observations = ObservationSubscriber(self, calibration, self.table, self.loop.offer_observation,
                                                      labels_topic=self.labels_topic, slop_ns=self.slop_ns,
                                                      on_reject=self._reject, jump_tolerance_ns=self.jump_tolerance_ns,
                                                      on_time_jump=self._on_time_jump)
        except SubscriberError as exc:
            raise StartupError(str(exc)) from exc
        self.loop.set_listening('waiting for observations')
        s, c0 = self.settings, calibration.cameras[0]
        goals = ', '.join(self.task.goals)
        self.get_logger().info(
            f'planner_node ready: task {self.task.name} (goals {goals}) from {self.task_path}; autoencoder '
            f'{self.checkpoint_path}, dynamics {self.dynamics_path} ({self.model.device}); {len(calibration.cameras)} '
            f'cameras ({", ".join(calibration.names)}) {c0.width}x{c0.height}, labels on {self.labels_topic}; '
            f'pusher pose from {self.pusher_pose_topic}; LS-RRT {s.rrt.max_samples} samples / {s.rrt.max_seconds:g} s; '
            f'step {s.envelope.max_step * 100:g} cm; {"enabled" if self.loop.enabled else "paused (call ~/enable)"}')

    # ------------------------------------------------------------------ callbacks (executor thread)
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _reject(self, cam: PinholeCamera, what: str, topic: str, exc: ImageRejected) -> None:
        self._warn((cam.name, what, exc.reason), f'{cam.name}: dropped {what} from {topic}: {exc}')

    def _on_time_jump(self, what: str) -> None:
        self.loop.time_jumped()
        self.get_logger().warn(f'{what}: a bag started over or a clock was reset; planning afresh '
                               f'({self.loop.counts["time_jumps"]} time jumps so far)')

    def _on_pusher_pose(self, msg: PoseStamped) -> None:
        if msg.header.frame_id != self.frame_id:
            self._warn(('pose', 'frame'), f'dropped a pusher pose in frame {msg.header.frame_id!r} (expected '
                                          f'{self.frame_id!r}) from {self.pusher_pose_topic}')
            return
        p = msg.pose.position
        stamp_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if not self.loop.offer_pusher_pose((p.x, p.y, p.z), stamp_s):
            self._warn(('pose', 'finite'), f'dropped a non-finite pusher pose from {self.pusher_pose_topic}')

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        changed, message = self.loop.set_enabled(bool(request.data))
        response.success, response.message = True, message
        if changed:
            self.get_logger().info(f'~/enable {str(request.data).lower()}: {message}')
        self._tick()
        return response

    def _describe_silence(self, now: float) -> str:
        o = self.observations
        return silence_reason(now, o.last_image_s, o.last_labels_s, o.created_s,
                              self.settings.loop.observation_timeout_s, o.last_observation_s)

    def _tick(self) -> None:
        if self.observations is not None:
            self.loop.check_inputs(self._describe_silence)
        now = time.monotonic()
        version = self.loop.version
        if version != self._published_version:
            self._published_version = version
            self.get_logger().info(f'{self.loop.state}: {self.loop.reason}')
            self._publish_diagnostics(now)
        elif now - self._last_diag >= self.diagnostics_period:
            self._publish_diagnostics(now)

    # ------------------------------------------------------------------ the worker thread
    def _work(self) -> None:
        try:
            self._work_loop()
        except Exception as exc:
            if not is_shutdown_error(exc, self.context):
                raise
            # rclpy went down under a cycle that was finishing (a stop, not a failure): the worker just ends

    def _work_loop(self) -> None:
        while not self.loop.stopped:
            job = self.loop.next_job(WORKER_POLL_S)
            if job is None:
                continue
            try:
                result = self.session.cycle(job.observation, now_s=job.now_s, observation_stamp_s=job.stamp_s)
            except CycleAborted as exc:
                self.loop.failed(job, exc)
                continue
            except Exception as exc:   # a model failure must not take the node down
                self.loop.failed(job, exc)
                self._warn(('cycle', type(exc).__name__), f'planning cycle failed: {type(exc).__name__}: {exc}')
                continue
            if self.loop.finish(job, result, self._publish_command, self._publish_plan):
                self._publish_markers(result.centers, job.stamp_s)

    def _publish_command(self, command: np.ndarray) -> None:
        msg = PoseStamped(header=Header(stamp=self.get_clock().now().to_msg(), frame_id=self.frame_id))
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in command)
        msg.pose.orientation.w = 1.0
        self._cmd_pub.publish(msg)

    def _publish_markers(self, centers: dict, stamp_s: float) -> None:
        plan = self.session.controller.plan          # the worker thread owns the session
        path = None if plan is None else np.asarray(plan.pusher_path, dtype=np.float64)
        self._markers_pub.publish(planner_markers(
            _stamp(stamp_s), self.frame_id, self.task.goals, self._colors, plan_path=path,
            centers=centers, command=self.loop.last_command, push_height=self.settings.envelope.push_height))

    def _publish_plan(self, plan, stamp_s: float) -> None:
        header = Header(stamp=_stamp(stamp_s), frame_id=self.frame_id)
        msg = PathMsg(header=header)
        z = float(self.settings.envelope.push_height)
        for x, y in np.asarray(plan.pusher_path, dtype=np.float64):
            pose = PoseStamped(header=header)
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = float(x), float(y), z
            pose.pose.orientation.w = 1.0
            msg.poses.append(pose)
        self._plan_pub.publish(msg)

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self, now: float) -> None:
        self._last_diag = now
        level, message, values = self.loop.report()
        if self.observations is not None:
            rejected = self.observations.rejected
            values['rejected_inputs'] = str(sum(rejected.values()))
            values.update({f'rejected_inputs_{r}': str(rejected[r]) for r in (*REASONS, *LABEL_REASONS)})
        values = {**values, 'task': self.task.name, 'pusher_pose_topic': self.pusher_pose_topic,
                  'device': str(self.model.device)}
        self._diagnostics.publish(kit.diagnostic_status(PLANNER_STATUS, level, message, values, str(self.model.device)))

    def destroy_node(self) -> None:
        """Stop the worker (its cycle is aborted within one model call) before the node goes."""
        self.loop.stop()
        if self._worker.is_alive():
            self._worker.join(WORKER_JOIN_S)
            if self._worker.is_alive():
                self.get_logger().warn(f'the planning thread did not stop within {WORKER_JOIN_S:g} s')
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point; ``args`` is a full argv (program name first), default ``sys.argv``."""
    return run_node(PlannerNode, prog='planner_node', parameters=PARAMETERS, argv=args,
                    description=f'LS-RRT + MPC on the synchronized camera images and object labels: pusher commands '
                                f'on {CMD_TOPIC},\nplans on {PLAN_TOPIC}, status on /diagnostics, service ~/enable '
                                '(std_srvs/SetBool).')


if __name__ == '__main__':
    sys.exit(main())
