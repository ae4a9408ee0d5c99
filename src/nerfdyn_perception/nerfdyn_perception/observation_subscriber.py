"""``ObservationSubscriber``: the camera-image and object-label subscriptions of a node, paired into
``MultiViewObservation`` s (the wiring model_node and planner_node share).

For every camera of the calibration it subscribes the camera's ``image_topic`` (sensor_msgs/Image rgb8,
bgr8, rgba8 or bgra8) and its label topic (``labels_topic`` with ``{camera}`` replaced, mono8 from
mask_node), both with sensor-data QoS and as raw CDR bytes (``image_codec.parse_image_cdr``: no Python
message object per image). Decoded arrays go into a ``ObservationSynchronizer``; every matched set is
handed to ``on_observation``. A message that cannot be used (another encoding, a size other than the
calibration's, truncated data) goes to ``on_reject(camera, what, topic, error)`` and is dropped.

Time jumping back (a looped bag, a restarted driver: header stamps more than ``jump_tolerance_ns``
older than the newest seen, or the node's clock going back, e.g. /clock under ``use_sim_time``) restarts
the synchronizer's queues and calls ``on_time_jump(description)`` once per jump, so the node can reset
what else it keeps by stamp; forward gaps are not jumps.

Label images are validated before they are queued (``masks.label_problem``: values outside the object
table, an implausible scatter of labels): a rejected one never reaches the encoder. ``rejected`` counts
rejections by reason.

It also remembers, per camera, when the last usable image and label image arrived (``clock()``,
monotonic seconds), so a node can name a camera that went silent.

Usage (inside a Node, after loading the calibration and the object table)::

    self.observations = ObservationSubscriber(self, calibration, table, self._on_observation,
                                              slop_ns=10_000_000, on_reject=self._on_reject)
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable

from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from nerfdyn_common.calibration import Calibration, PinholeCamera
from nerfdyn_common.node_runner import on_clock_jump_back
from nerfdyn_common.topics import LABELS_TOPIC
from nerfdyn_common.topics import labels_topic as format_labels_topic
from nerfdyn_perception.image_codec import BAD_SIZE, ImageRejected, decode_color, decode_labels, parse_image_cdr
from nerfdyn_perception.masks import ObjectTable, label_problem
from nerfdyn_perception.observation import MultiViewObservation, ObservationSynchronizer

DEFAULT_LABELS_TOPIC = LABELS_TOPIC
IMAGE, LABELS = 'an image', 'a label image'     # the ``what`` handed to ``on_reject``
DEFAULT_JUMP_TOLERANCE_NS = 1_000_000_000

ObservationCallback = Callable[[MultiViewObservation], None]
RejectCallback = Callable[[PinholeCamera, str, str, ImageRejected], None]


class SubscriberError(ValueError):
    """A configuration the subscriptions cannot be made with (bad labels topic, mismatched calibration)."""


def labels_topics(calibration: Calibration, labels_topic: str = DEFAULT_LABELS_TOPIC) -> dict[str, str]:
    """Camera name → its label topic; raises ``SubscriberError`` if the pattern lacks ``{camera}`` or a
    label topic is also an image topic."""
    if '{camera}' not in labels_topic:
        raise SubscriberError(f'labels_topic {labels_topic!r} must contain {{camera}} (one topic per camera)')
    topics = {c.name: format_labels_topic(c.name, labels_topic) for c in calibration.cameras}
    image_topics = {c.image_topic for c in calibration.cameras}
    for name, topic in topics.items():
        if topic in image_topics:
            raise SubscriberError(f'labels topic {topic!r} of camera {name!r} is also an image topic')
    return topics


class ObservationSubscriber:
    """Image + label subscriptions of every calibrated camera → ``on_observation(MultiViewObservation)``.

    Callbacks run in the node's executor (in ``callback_group`` if given). ``on_observation`` gets every
    matched set as it completes; a node that is slower than the cameras keeps the newest and drops the rest.

    Attributes:
        sync: the ``ObservationSynchronizer`` (its ``sync.stats`` count matched and dropped messages).
        topics: camera name → label topic.
        last_image_s, last_labels_s: camera name → ``clock()`` time of its last usable image / label
            image, or None before the first.
        last_observation_s: ``clock()`` time of the last matched observation, or None.
        created_s: ``clock()`` time the subscriptions were made (to time a camera that never sent anything).
        images, labels: usable messages received per camera.
        rejected: rejected messages by reason (``ImageRejected.reason``).
    """

    def __init__(self, node: Node, calibration: Calibration, table: ObjectTable, on_observation: ObservationCallback,
                 *, labels_topic: str = DEFAULT_LABELS_TOPIC, slop_ns: int = 10_000_000, queue_size: int = 5,
                 on_reject: RejectCallback | None = None, callback_group=None,
                 clock: Callable[[], float] = time.monotonic, jump_tolerance_ns: int = DEFAULT_JUMP_TOLERANCE_NS,
                 on_time_jump: Callable[[str], None] | None = None) -> None:
        self.node = node
        self.calibration = calibration
        self.labels_topic = labels_topic
        self.topics = labels_topics(calibration, labels_topic)
        self.table = table
        try:
            self.sync = ObservationSynchronizer(calibration, table, slop_ns=int(slop_ns), queue_size=queue_size,
                                                jump_tolerance_ns=int(jump_tolerance_ns))
        except ValueError as exc:
            raise SubscriberError(str(exc)) from exc
        self._on_observation = on_observation
        self._on_reject = on_reject
        self._on_time_jump = on_time_jump
        self.rejected: Counter[str] = Counter()
        self._clock = clock
        names = calibration.names
        self.last_image_s: dict[str, float | None] = dict.fromkeys(names)
        self.last_labels_s: dict[str, float | None] = dict.fromkeys(names)
        self.images: dict[str, int] = dict.fromkeys(names, 0)
        self.labels: dict[str, int] = dict.fromkeys(names, 0)
        self.last_observation_s: float | None = None
        self.created_s = clock()
        self.subscriptions = []
        self._clock_jumps = on_clock_jump_back(node, int(jump_tolerance_ns), self._on_clock_back)
        for cam in calibration.cameras:
            topic = self.topics[cam.name]
            try:
                self.subscriptions.append(node.create_subscription(
                    Image, cam.image_topic, lambda data, c=cam: self._on_image(c, data), qos_profile_sensor_data,
                    raw=True, callback_group=callback_group))
                self.subscriptions.append(node.create_subscription(
                    Image, topic, lambda data, c=cam: self._on_labels(c, data), qos_profile_sensor_data,
                    raw=True, callback_group=callback_group))
            except InvalidTopicNameException as exc:
                self.destroy()
                raise SubscriberError(f'labels_topic {labels_topic!r} gives an invalid topic name {topic!r} for '
                                      f'camera {cam.name!r}: {exc}') from exc

    def destroy(self) -> None:
        """Remove the subscriptions from the node."""
        for sub in self.subscriptions:
            self.node.destroy_subscription(sub)
        self.subscriptions = []
        if self._clock_jumps is not None:
            self._clock_jumps.unregister()
            self._clock_jumps = None

    # ------------------------------------------------------------------ callbacks
    def _reject(self, cam: PinholeCamera, what: str, topic: str, exc: ImageRejected) -> None:
        self.rejected[exc.reason] += 1
        if self._on_reject is not None:
            self._on_reject(cam, what, topic, exc)

    def _on_image(self, cam: PinholeCamera, data: bytes) -> None:
        try:
            msg = parse_image_cdr(data)
            rgb = decode_color(msg, (cam.width, cam.height)).rgb()      # a copy: safe to queue
        except ImageRejected as exc:
            self._reject(cam, IMAGE, cam.image_topic, exc)
            return
        self.last_image_s[cam.name] = self._clock()
        self.images[cam.name] += 1
        self._emit(self.sync.add_image, cam.name, msg.stamp_ns, rgb)

    def _on_labels(self, cam: PinholeCamera, data: bytes) -> None:
        topic = self.topics[cam.name]
        try:
            msg = parse_image_cdr(data)
            labels = decode_labels(msg)
            if labels.shape != (cam.height, cam.width):
                raise ImageRejected(BAD_SIZE, f'labels {labels.shape[1]}x{labels.shape[0]} but the calibration '
                                              f'says {cam.width}x{cam.height}')
            problem = label_problem(labels, self.table)
            if problem is not None:
                raise ImageRejected(*problem)
        except ImageRejected as exc:
            self._reject(cam, LABELS, topic, exc)
            return
        self.last_labels_s[cam.name] = self._clock()
        self.labels[cam.name] += 1
        self._emit(self.sync.add_labels, cam.name, msg.stamp_ns, labels.copy())

    def _on_clock_back(self, now_ns: int) -> None:
        if self.sync.sync.clock_jumped(now_ns):
            self._time_jumped()

    def _time_jumped(self) -> None:
        if self._on_time_jump is not None:
            self._on_time_jump(self.sync.sync.jumps.describe_last())

    def _emit(self, add, camera: str, stamp_ns: int, array) -> None:
        jumps = self.sync.sync.stats.time_jumps
        obs: MultiViewObservation | None = add(camera, stamp_ns, array)
        if self.sync.sync.stats.time_jumps != jumps:
            self._time_jumped()
        if obs is None:
            return
        self.last_observation_s = self._clock()
        self._on_observation(obs)
