"""The cell's messages (topics: ``nerfdyn_common.topics``), built with the ``rosbags`` type store (no rclpy).

One set of builders serves ``datagen`` (which writes bags without a ROS graph) and ``sim_node``
(which publishes the same CDR bytes with ``Publisher.publish(bytes)``), so a generated bag and a
live recording carry identical messages. rclpy deserializes these bytes into its own classes.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from rosbags.typesys import Stores, get_typestore

from nerfdyn_common.calibration import PinholeCamera
from nerfdyn_common.topics import (  # noqa: F401  (re-exported: m.<TOPIC> in the sim and tools)
    CAMERA_INFO,
    CMD_POSE_TOPIC,
    IMAGE,
    LATCHED,
    MARKER_ARRAY,
    MARKERS_TOPIC,
    OBJECT_POSES_TOPIC,
    POSE_ARRAY,
    POSE_STAMPED,
    PUSHER_POSE_TOPIC,
    RELIABLE,
    SCENE_TOPIC,
    SENSOR,
    STRING,
    WORLD_FRAME,
    TopicSpec,
    camera_info_topic,
    cell_topics,
    image_topic,
    optical_frame,
)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_T = TYPESTORE.types


def header(stamp_ns: int, frame_id: str):
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return _T['std_msgs/msg/Header'](stamp=_T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec),
                                     frame_id=frame_id)


def stamp_to_ns(stamp) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time`` (rosbags or rclpy)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def image_msg(rgb: np.ndarray, stamp_ns: int, frame_id: str):
    """sensor_msgs/Image (rgb8) from an (H, W, 3) uint8 array."""
    h, w, _ = rgb.shape
    return _T[IMAGE](header=header(stamp_ns, frame_id), height=h, width=w, encoding='rgb8', is_bigendian=0,
                     step=3 * w, data=np.ascontiguousarray(rgb, dtype=np.uint8).reshape(-1))


def camera_info_msg(camera: PinholeCamera, stamp_ns: int):
    """sensor_msgs/CameraInfo of an undistorted pinhole camera (frame = the camera's optical frame)."""
    P = np.zeros((3, 4))
    P[:, :3] = camera.K
    return _T[CAMERA_INFO](
        header=header(stamp_ns, optical_frame(camera.name)), height=camera.height, width=camera.width,
        distortion_model='plumb_bob', d=np.zeros(5), k=camera.K.astype(np.float64).reshape(-1),
        r=np.eye(3).reshape(-1), p=P.reshape(-1), binning_x=0, binning_y=0,
        roi=_T['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def pose(p: np.ndarray):
    """geometry_msgs/Pose from [x, y, z] or [x, y, z, qx, qy, qz, qw]."""
    p = np.asarray(p, dtype=np.float64).reshape(-1)
    q = p[3:7] if p.size >= 7 else np.array([0.0, 0.0, 0.0, 1.0])
    return _T['geometry_msgs/msg/Pose'](
        position=_T['geometry_msgs/msg/Point'](x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=_T['geometry_msgs/msg/Quaternion'](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def pose_to_array(msg_pose) -> np.ndarray:
    """(7,) [x, y, z, qx, qy, qz, qw] from a geometry_msgs/Pose (rosbags or rclpy)."""
    p, q = msg_pose.position, msg_pose.orientation
    return np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w], dtype=np.float64)


def pose_stamped_msg(p: np.ndarray, stamp_ns: int, frame_id: str = WORLD_FRAME):
    return _T[POSE_STAMPED](header=header(stamp_ns, frame_id), pose=pose(p))


def pose_array_msg(poses: np.ndarray, stamp_ns: int, frame_id: str = WORLD_FRAME):
    return _T[POSE_ARRAY](header=header(stamp_ns, frame_id), poses=[pose(p) for p in np.asarray(poses)])


def string_msg(text: str):
    return _T[STRING](data=text)


def serialize(msg) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes | memoryview, msgtype: str):
    return TYPESTORE.deserialize_cdr(data, msgtype)


def restamp_cdr(data: bytes | memoryview, msgtype: str, stamp_ns: Callable[[int], int]) -> bytes:
    """CDR bytes of a message with its ``header.stamp`` t replaced by ``stamp_ns(t)`` (ns); a message
    without a header comes back unchanged."""
    msg = deserialize(data, msgtype)
    head = getattr(msg, 'header', None)
    if head is None:
        return bytes(data)
    sec, nsec = divmod(int(stamp_ns(stamp_to_ns(head.stamp))), 1_000_000_000)
    head.stamp = _T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec)
    return serialize(msg)


def image_to_array(msg) -> np.ndarray:
    """(H, W, 3) uint8 RGB from an rgb8/bgr8/rgba8/bgra8 sensor_msgs/Image (rosbags or rclpy)."""
    channels = {'rgb8': 3, 'bgr8': 3, 'rgba8': 4, 'bgra8': 4}
    if msg.encoding not in channels:
        raise ValueError(f'unsupported image encoding {msg.encoding!r} (expected one of {sorted(channels)})')
    c = channels[msg.encoding]
    buf = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data, dtype=np.uint8)
    if msg.step < msg.width * c or buf.size < msg.step * msg.height:
        raise ValueError(f'image data too short: {buf.size} bytes for {msg.width}x{msg.height} {msg.encoding}')
    img = buf[: msg.step * msg.height].reshape(msg.height, msg.step)[:, : msg.width * c].reshape(
        msg.height, msg.width, c)
    if msg.encoding.startswith('bgr'):
        img = img[..., 2::-1]
    return np.ascontiguousarray(img[..., :3])
