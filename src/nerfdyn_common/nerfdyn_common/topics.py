"""The cell's topic names, frames and QoS classes: every node, tool and test takes them from here.

Pure module: the QoS profiles and message classes import rclpy only when asked for.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

# ---------------------------------------------------------------------- frames
WORLD_FRAME = 'world'            # the table: x, y on its surface, z up, meters


def optical_frame(camera: str) -> str:
    """The OpenCV optical frame of a camera (x right, y down, z forward)."""
    return f'{camera}_optical_frame'


# ---------------------------------------------------------------------- message types
IMAGE = 'sensor_msgs/msg/Image'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
POSE_ARRAY = 'geometry_msgs/msg/PoseArray'
STRING = 'std_msgs/msg/String'
MARKER_ARRAY = 'visualization_msgs/msg/MarkerArray'

# ---------------------------------------------------------------------- topics
CMD_POSE_TOPIC = '/pusher/cmd_pose'            # planner_node -> the cell (sim_node or the robot bridge)
OBJECT_POSES_TOPIC = '/sim/object_poses'       # sim_node's ground truth (evaluation only)
PUSHER_POSE_TOPIC = '/sim/pusher_pose'         # the measured pusher pose (sim_node's)
SCENE_TOPIC = '/sim/scene'
LABELS_TOPIC = '/{camera}/object_labels'       # mask_node's labels, one topic per camera
LATENTS_TOPIC = '/nerfdyn/latents'             # model_node (layout: nerfdyn_common.latents)
CENTERS_TOPIC = '/nerfdyn/object_centers'
RENDER_TOPIC = '/nerfdyn/render'
PLAN_TOPIC = '/nerfdyn/plan'
MARKERS_TOPIC = '/nerfdyn/markers'             # planner_node's; recorded on request (record --markers)
DIAGNOSTICS_TOPIC = '/diagnostics'             # keys: nerfdyn_common.status


def image_topic(camera: str) -> str:
    return f'/{camera}/image_raw'


def camera_info_topic(camera: str) -> str:
    return f'/{camera}/camera_info'


def labels_topic(camera: str, fmt: str = LABELS_TOPIC) -> str:
    return fmt.replace('{camera}', camera)


# ---------------------------------------------------------------------- QoS classes
# 'sensor' = best effort (images), 'reliable' = commands and state, 'latched' = transient local.
SENSOR, RELIABLE, LATCHED = 'sensor', 'reliable', 'latched'


@dataclass(frozen=True)
class TopicSpec:
    name: str
    msgtype: str
    qos: str


def cell_topics(camera_names: list[str]) -> list[TopicSpec]:
    """Every topic of the cell, in a fixed order (the same in datagen bags and live recordings)."""
    topics = []
    for name in camera_names:
        topics.append(TopicSpec(image_topic(name), IMAGE, SENSOR))
        topics.append(TopicSpec(camera_info_topic(name), CAMERA_INFO, SENSOR))
    topics += [
        TopicSpec(CMD_POSE_TOPIC, POSE_STAMPED, RELIABLE),
        TopicSpec(OBJECT_POSES_TOPIC, POSE_ARRAY, RELIABLE),
        TopicSpec(PUSHER_POSE_TOPIC, POSE_STAMPED, RELIABLE),
        TopicSpec(SCENE_TOPIC, STRING, LATCHED),
    ]
    return topics


def qos_profile(qos_class: str, reliable_depth: int = 10):
    """The rclpy QoS of a topic class (SENSOR, RELIABLE or LATCHED; LATCHED keeps one message)."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    if qos_class == SENSOR:
        return qos_profile_sensor_data
    if qos_class == LATCHED:
        return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    if qos_class == RELIABLE:
        return QoSProfile(depth=reliable_depth, reliability=ReliabilityPolicy.RELIABLE)
    raise ValueError(f'unknown QoS class {qos_class!r}')


def rclpy_message_class(msgtype: str) -> type:
    """The rclpy class of ``pkg/msg/Name`` (e.g. ``sensor_msgs/msg/Image``), what rosidl_runtime_py does."""
    try:
        pkg, kind, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ValueError, ImportError, AttributeError) as exc:
        raise ValueError(f'cannot import ROS message type {msgtype!r}: {exc}') from exc
