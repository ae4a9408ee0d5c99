"""``sim_node``: the pybullet cell standing in for the Panda and four cameras.

Publishes what real drivers would (``/camN/image_raw`` rgb8, ``/camN/camera_info``), plus ground truth
for evaluation (``/sim/object_poses``, ``/sim/pusher_pose``, ``/sim/scene``); executes validated
``/pusher/cmd_pose`` commands; ``/sim/reset`` (std_srvs/Trigger) samples a new scene.

Fault injection: the parameter ``muted_cameras`` (string array, default empty, the only one that can be
changed at run time, e.g. with rcl_interfaces/SetParameters) is read every frame; a muted camera
publishes neither its image nor its camera_info, as if its driver had stopped.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import yaml
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from nerfdyn_common import messages as m
from nerfdyn_common.calibration import default_calibration_path, write_calibration
from nerfdyn_common.commands import WRONG_FRAME, RejectionCounter
from nerfdyn_common.node_kit import DiagnosticsPublisher, declare_parameters, diagnostic_status, floats, ints
from nerfdyn_common.node_runner import guarded_publisher, run_node
from nerfdyn_common.speed_limits import (
    DEFAULT_MAX_RATE_HZ,
    DEFAULT_MAX_SPEED,
    SPEED_REASONS,
    SpeedLimiter,
    SpeedLimits,
)
from nerfdyn_common.status import OK, SIM_STATUS, WARN
from nerfdyn_common.topics import qos_profile, rclpy_message_class
from nerfdyn_sim.cameras import RigConfig
from nerfdyn_sim.cell import CellConfig, PushingCell, scene_from_layout
from nerfdyn_sim.cell_messages import camera_messages, ground_truth_messages, scene_message
from nerfdyn_sim.palette import MAX_OBJECTS

# commands are kept, not dropped, while a step executes: every one is judged and counted
COMMAND_QUEUE_DEPTH = 1000
MUTED_CAMERAS = 'muted_cameras'


def load_layout(path: str) -> dict:
    """The scene layout of a YAML file: its ``initial`` section (a planner task file) or the whole file."""
    data = yaml.safe_load(Path(path).read_text())
    layout = data.get('initial', data) if isinstance(data, dict) else None
    if not isinstance(layout, dict):
        raise ValueError(f'{path}: no scene layout (objects, pusher) in it')
    scene_from_layout(layout)          # validate now: a bad file stops the node at start-up
    return layout


# name: (default, description, descriptor constraints); all read-only (muted_cameras, below, is not)
PARAMETERS: dict[str, tuple] = {
    'rate_hz': (10.0, 'camera frame rate (Hz)', floats(0.1, 120.0)),
    'image_width': (64, 'image width (pixels)', ints(8, 4096)),
    'image_height': (64, 'image height (pixels)', ints(8, 4096)),
    'num_objects': (4, 'boxes in the scene besides the pusher', ints(0, MAX_OBJECTS)),
    'seed': (0, 'scene seed; /sim/reset k uses seed + k', {}),
    'show_panda': (False, 'render the Franka Panda holding the pusher (about 20 ms per view)', {}),
    'publish_ground_truth': (True, 'publish /sim/object_poses and /sim/pusher_pose', {}),
    'calibration_path': ('', 'where to write the calibration YAML (default $ROS_HOME/nerfdyn/calibration.yaml)', {}),
    'max_speed': (DEFAULT_MAX_SPEED, 'fastest pusher motion (m/s) a command may ask for since the previous one; '
                                     'a faster command is rejected and counted (too_fast)',
                  floats(0.001, 2.0)),
    'max_command_rate_hz': (DEFAULT_MAX_RATE_HZ, 'most pusher commands per second; more are rejected and counted '
                                                 '(too_frequent)',
                            floats(0.1, 1000.0)),
    'scene_path': ('', "YAML whose 'initial' section (a planner task file) or whole content is the scene layout to "
                       "build instead of a random one; /sim/reset rebuilds it", {}),
}


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__('sim_node')
        p = self._declare_parameters()
        cell_cfg = CellConfig(show_panda=p['show_panda'])
        self.cell = PushingCell(cell_cfg, RigConfig(width=p['image_width'], height=p['image_height']))
        self.num_objects = p['num_objects']
        self.seed = p['seed']
        self.layout = load_layout(p['scene_path']) if p['scene_path'] else None
        if self.layout is not None:
            self.num_objects = len(self.layout['objects'])
        self.resets = 0
        self.frames_published = 0
        self.counter = RejectionCounter()
        # 10 ms of slack: DDS may deliver two commands a little closer together than they were sent
        self.speed = SpeedLimiter(SpeedLimits(p['max_speed'], p['max_command_rate_hz'], time_slack_s=0.01))
        self.camera_names = tuple(c.name for c in self.cell.cameras)
        self._camera_topics = {name: (m.image_topic(name), m.camera_info_topic(name)) for name in self.camera_names}
        self.add_on_set_parameters_callback(self._check_muted_cameras)
        self.add_post_set_parameters_callback(self._log_muted_cameras)

        self._cell_publishers = {}
        for topic in m.cell_topics([c.name for c in self.cell.cameras]):
            if topic.name == m.CMD_POSE_TOPIC:
                continue
            if topic.name in (m.OBJECT_POSES_TOPIC, m.PUSHER_POSE_TOPIC) and not p['publish_ground_truth']:
                continue
            qos = qos_profile(topic.qos)
            msg_class = rclpy_message_class(topic.msgtype)
            # guarded: a frame still being published while rclpy shuts down sends nothing (and raises nothing)
            self._cell_publishers[topic.name] = guarded_publisher(self, msg_class, topic.name, qos)
        self._diagnostics = DiagnosticsPublisher(self)
        self.create_subscription(PoseStamped, m.CMD_POSE_TOPIC, self._on_command,
                                 qos_profile(m.RELIABLE, reliable_depth=COMMAND_QUEUE_DEPTH))
        self.create_service(Trigger, '/sim/reset', self._on_reset)

        self.calibration_path = p['calibration_path'] or str(default_calibration_path())
        write_calibration(self.calibration_path, self.cell.cameras)
        self._reset_scene(self.seed)
        self.create_timer(1.0 / p['rate_hz'], self._publish_frame)
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(
            f'cell ready: {self.num_objects} objects, seed {self.seed}, {len(self.cell.cameras)} cameras '
            f'{p["image_width"]}x{p["image_height"]} at {p["rate_hz"]:.1f} Hz, Panda '
            f'{"shown" if p["show_panda"] else "hidden"}; calibration written to {self.calibration_path}')

    def _declare_parameters(self) -> dict:
        values = declare_parameters(self, PARAMETERS)
        # Declared by type and then set to [] (an empty list literal would be typed as a byte array).
        muted = self.declare_parameter(MUTED_CAMERAS, Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description='fault injection, changeable at run time and read every frame: cameras (e.g. [cam2]) '
                        'that publish neither image nor camera_info; default: none'))
        if muted.type_ == Parameter.Type.NOT_SET:
            self.set_parameters([Parameter(MUTED_CAMERAS, Parameter.Type.STRING_ARRAY, [])])
        return values

    def muted_cameras(self) -> set[str]:
        """The cameras muted right now (parameter ``muted_cameras``)."""
        return set(self.get_parameter(MUTED_CAMERAS).value or ())

    def _check_muted_cameras(self, params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name != MUTED_CAMERAS:
                continue
            unknown = sorted(set(param.value or ()) - set(self.camera_names))
            if unknown:
                return SetParametersResult(successful=False, reason=f'{MUTED_CAMERAS}: unknown camera(s) {unknown}; '
                                                                    f'cameras: {list(self.camera_names)}')
        return SetParametersResult(successful=True)

    def _log_muted_cameras(self, params: list[Parameter]) -> None:
        if any(p.name == MUTED_CAMERAS for p in params):
            muted = sorted(self.muted_cameras())
            self.get_logger().warn(f'muted cameras: {", ".join(muted)}' if muted else 'no camera muted')

    # -------------------------------------------------------------- callbacks
    def _reset_scene(self, seed: int) -> None:
        if self.layout is not None:
            scene = scene_from_layout(self.layout, self.cell.config, seed)
            self.cell.build(scene)
        else:
            scene = self.cell.reset(seed, self.num_objects)
        self.speed.reset()     # the pusher was placed anew: the next command is judged by geometry alone
        self._publish(*scene_message(scene, self.get_clock().now().nanoseconds))
        names = ', '.join(o.name for o in scene.objects)
        self.get_logger().info(f'new scene (seed {seed}): {names}; pusher at {np.round(scene.pusher.position, 3)}')

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.resets += 1
        seed = self.seed + self.resets
        try:
            self._reset_scene(seed)
        except RuntimeError as exc:
            response.success, response.message = False, f'reset failed: {exc}'
            self.get_logger().error(response.message)
            return response
        response.success = True
        response.message = f'scene seed {seed} with {self.num_objects} objects'
        return response

    def _on_command(self, msg: PoseStamped) -> None:
        p = msg.pose.position
        now = time.monotonic()   # speed is wall-clock speed, whatever clock the node runs on
        if msg.header.frame_id != m.WORLD_FRAME:
            result_reason = WRONG_FRAME
        else:
            result_reason = self.speed.check((p.x, p.y), now)
            if result_reason is None:
                result_reason = self.cell.command_pusher((p.x, p.y, p.z)).reason
            if result_reason is None:
                self.speed.accept((p.x, p.y), now)
        self.counter.record(result_reason)
        if result_reason is not None:
            self.get_logger().warn(
                f'rejected pusher command ({result_reason}): ({p.x:.3f}, {p.y:.3f}, {p.z:.3f}) in frame '
                f'{msg.header.frame_id!r}; last accepted {np.round(self.cell.pusher_target, 3)}; '
                f'{self.counter.total_rejected} rejected so far', throttle_duration_sec=1.0)

    def _publish_frame(self) -> None:
        stamp = self.get_clock().now().nanoseconds
        muted = {t for name in self.muted_cameras() for t in self._camera_topics.get(name, ())}
        for topic, data in camera_messages(self.cell, self.cell.render(), stamp):
            if topic not in muted:
                self._publish(topic, data)
        for topic, data in ground_truth_messages(self.cell, stamp):
            self._publish(topic, data)
        self.frames_published += 1

    def _publish(self, topic: str, data: bytes) -> None:
        pub = self._cell_publishers.get(topic)
        if pub is not None:
            pub.publish(data)   # CDR bytes from nerfdyn_common.messages: the same bytes datagen writes

    def _publish_diagnostics(self) -> None:
        rejected = self.counter.total_rejected
        message = f'{rejected} commands rejected' if rejected else 'all commands accepted'
        speed = {r: self.counter.rejected.get(r, 0) for r in SPEED_REASONS}
        values = {**self.counter.summary(), **speed, 'frames_published': self.frames_published, 'resets': self.resets,
                  MUTED_CAMERAS: ','.join(sorted(self.muted_cameras()))}
        self._diagnostics.publish(diagnostic_status(SIM_STATUS, WARN if rejected else OK, message, values, 'pybullet'))

    def destroy_node(self) -> None:
        self.cell.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point; ``args`` is a full argv (program name first), default ``sys.argv``."""
    # A bad scene or calibration path fails in yaml, the scene builder or the file system: exit 2 as well.
    return run_node(SimNode, prog='sim_node', parameters=PARAMETERS, argv=args,
                    startup_errors=(ValueError, OSError, yaml.YAMLError),
                    description='The pybullet cell: /camN/image_raw and /camN/camera_info, ground truth on /sim/*, '
                                'pusher commands from\n/pusher/cmd_pose, /sim/reset; fault injection with the '
                                'run-time parameter muted_cameras.')


if __name__ == '__main__':
    sys.exit(main())
