"""The demo's monitor node: subscribes what the demo draws, checks and counts."""

from __future__ import annotations

import contextlib
from collections.abc import Callable

import numpy as np
import yaml

from nerfdyn_bringup.demo_report import typed_value
from nerfdyn_bringup.demo_rules import SIM_CAMERAS, MessageCounter, ground_truth_centers, scene_object_names
from nerfdyn_common.latents import parse_latents_message
from nerfdyn_common.status import PLANNER_STATUS, PlannerState
from nerfdyn_common.status import PlannerKey as K
from nerfdyn_common.topics import (
    CENTERS_TOPIC,
    DIAGNOSTICS_TOPIC,
    LATCHED,
    LATENTS_TOPIC,
    OBJECT_POSES_TOPIC,
    PLAN_TOPIC,
    RELIABLE,
    RENDER_TOPIC,
    SCENE_TOPIC,
    SENSOR,
    qos_profile,
)
from nerfdyn_common.topics import CMD_POSE_TOPIC as CMD_TOPIC


class Monitor:
    """The demo's rclpy node: subscribes what it draws, checks and counts (see the module docstring).

    Big messages (images, labels, renders, latents) are taken raw and deserialized only when drawn.
    """

    def __init__(self, domain_id: int, camera: str, clock: Callable[[], float]):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray, PoseStamped
        from nav_msgs.msg import Path as PathMsg
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import Image
        from std_msgs.msg import Float32MultiArray, String

        self._rclpy = rclpy
        self.clock = clock
        self.camera = camera
        self.counter = MessageCounter()
        self.diag_counter = MessageCounter()
        self.image_raw: bytes | None = None
        self.render_raw: bytes | None = None
        self.latents_raw: bytes | None = None
        self.plan: np.ndarray | None = None
        self.model_centers: np.ndarray | None = None
        self.scene_names: list[str] | None = None
        self.gt_positions: np.ndarray | None = None
        self.gt_first: np.ndarray | None = None
        self.planner_values: dict[str, str] = {}
        self.planner_message = ''
        self.planner_seen_at: float | None = None
        self.planning_s: list[float] = []
        self._plans_published = 0
        self.pushes = 0
        self.first_push_at: float | None = None
        self.events: list[str] = []
        self._Image = Image
        self._Float32MultiArray = Float32MultiArray

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('nerfdyn_demo_monitor', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        reliable = qos_profile(RELIABLE, reliable_depth=50)   # deeper than the publishers': never lose a count
        latched = qos_profile(LATCHED)
        sensor = qos_profile(SENSOR)
        sub = self.node.create_subscription
        cameras = list(dict.fromkeys([*SIM_CAMERAS, camera]))
        for cam in cameras:
            topic = f'/{cam}/image_raw'
            sub(Image, topic, self._on_image(topic, cam == camera), sensor, raw=True)
            topic = f'/{cam}/object_labels'
            sub(Image, topic, self._count(topic), sensor, raw=True)
        sub(Image, RENDER_TOPIC, self._on_render, sensor, raw=True)
        sub(Float32MultiArray, LATENTS_TOPIC, self._on_latents, reliable, raw=True)
        sub(PoseArray, CENTERS_TOPIC, self._on_centers, reliable)
        sub(PathMsg, PLAN_TOPIC, self._on_plan, latched)
        sub(PoseStamped, CMD_TOPIC, self._on_command, reliable)
        sub(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, reliable)
        sub(PoseArray, OBJECT_POSES_TOPIC, self._on_object_poses, reliable)
        sub(String, SCENE_TOPIC, self._on_scene, latched)

    # ---------------------------------------------------------------- callbacks
    def _count(self, topic: str):
        return lambda _msg: self.counter.add(topic, self.clock())

    def _on_image(self, topic: str, keep: bool):
        def cb(raw: bytes) -> None:
            self.counter.add(topic, self.clock())
            if keep:
                self.image_raw = raw
        return cb

    def _on_render(self, raw: bytes) -> None:
        self.counter.add(RENDER_TOPIC, self.clock())
        self.render_raw = raw

    def _on_latents(self, raw: bytes) -> None:
        self.counter.add(LATENTS_TOPIC, self.clock())
        self.latents_raw = raw

    def _on_centers(self, msg) -> None:
        self.counter.add(CENTERS_TOPIC, self.clock())
        self.model_centers = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses]).reshape(-1, 3)

    def _on_plan(self, msg) -> None:
        self.counter.add(PLAN_TOPIC, self.clock())
        self.plan = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                              for p in msg.poses]).reshape(-1, 3)
        self.event(f'new plan: {len(msg.poses)} pusher poses')

    def _on_command(self, _msg) -> None:
        t = self.clock()
        self.counter.add(CMD_TOPIC, t)
        self.pushes += 1
        if self.first_push_at is None:
            self.first_push_at = t
            self.event('first pusher command')

    def _on_diagnostics(self, msg) -> None:
        t = self.clock()
        self.counter.add(DIAGNOSTICS_TOPIC, t)
        for status in msg.status:
            self.diag_counter.add(status.name, t)
            if status.name != PLANNER_STATUS:
                continue
            values = {kv.key: kv.value for kv in status.values}
            if self.planner_seen_at is None:
                self.planner_seen_at = t
                self.event('planner_node is up')
            state, reason = values.get(K.STATE), values.get(K.REASON)
            old_state, old_reason = self.planner_values.get(K.STATE), self.planner_values.get(K.REASON)
            # every state change; reason changes too (shown, not interpreted), except the step counter while executing
            if state != old_state or (reason != old_reason and state != PlannerState.EXECUTING):
                self.event(f'planner {state}: {reason}')
            plans = typed_value(values.get(K.PLANS_PUBLISHED, '0'))
            if isinstance(plans, int) and plans > self._plans_published:
                planning = typed_value(values.get(K.LAST_PLANNING_S, ''))
                if isinstance(planning, int | float):
                    self.planning_s.append(float(planning))
                self.event(f'plan {plans}: planned for {values.get(K.LAST_PLANNING_S)} s at '
                           f'{values.get(K.EXPANSIONS_PER_SECOND)} expansions/s')
                self._plans_published = plans
            self.planner_values, self.planner_message = values, status.message

    def _on_object_poses(self, msg) -> None:
        self.counter.add(OBJECT_POSES_TOPIC, self.clock())
        self.gt_positions = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses]).reshape(-1, 3)
        if self.gt_first is None:
            self.gt_first = self.gt_positions.copy()

    def _on_scene(self, msg) -> None:
        self.counter.add(SCENE_TOPIC, self.clock())
        try:
            self.scene_names = scene_object_names(msg.data)
        except (ValueError, KeyError, TypeError, yaml.YAMLError) as exc:
            self.event(f'ignored a /sim/scene message: {exc}')
            return
        self.gt_first = None
        self.event(f'scene: objects {", ".join(self.scene_names)}')

    def event(self, text: str) -> None:
        self.events.append(f'[{self.clock():7.1f} s] {text}')

    # ---------------------------------------------------------------- reading
    def spin_once(self, timeout: float) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def _decode(self, raw: bytes | None) -> np.ndarray | None:
        if raw is None:
            return None
        from rclpy.serialization import deserialize_message

        from nerfdyn_common.messages import image_to_array

        try:
            return image_to_array(deserialize_message(raw, self._Image))
        except (ValueError, TypeError) as exc:
            self.event(f'undecodable image: {exc}')
            return None

    def camera_image(self) -> np.ndarray | None:
        return self._decode(self.image_raw)

    def render_image(self) -> np.ndarray | None:
        return self._decode(self.render_raw)

    def centers_with_names(self) -> list[tuple[str, np.ndarray]]:
        """The model's centers named by the latest latents (``nerfdyn_common.latents``); '' when unknown."""
        if self.model_centers is None:
            return []
        names: list[str] = []
        if self.latents_raw is not None:
            from rclpy.serialization import deserialize_message

            with contextlib.suppress(Exception):
                msg = deserialize_message(self.latents_raw, self._Float32MultiArray)
                names = list(parse_latents_message(msg)[0])
        if len(names) != len(self.model_centers):
            names = [''] * len(self.model_centers)
        return list(zip(names, self.model_centers, strict=True))

    def ground_truth(self) -> dict[str, np.ndarray] | None:
        if self.scene_names is None or self.gt_positions is None or len(self.scene_names) != len(self.gt_positions):
            return None
        return ground_truth_centers(self.scene_names, self.gt_positions)

    def initial_ground_truth(self) -> dict[str, np.ndarray]:
        if self.scene_names is None or self.gt_first is None or len(self.scene_names) != len(self.gt_first):
            return {}
        return ground_truth_centers(self.scene_names, self.gt_first)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.executor.remove_node(self.node)
            self.node.destroy_node()
        with contextlib.suppress(Exception):
            self._rclpy.shutdown(context=self.context)
