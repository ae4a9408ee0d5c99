"""rclpy message classes from ROS type names (what rosidl_runtime_py does, without needing it)."""

from __future__ import annotations

import importlib


def rclpy_message_class(msgtype: str) -> type:
    """The rclpy class of ``pkg/msg/Name`` (e.g. ``sensor_msgs/msg/Image``)."""
    try:
        pkg, kind, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ValueError, ImportError, AttributeError) as exc:
        raise ValueError(f'cannot import ROS message type {msgtype!r}: {exc}') from exc


def qos_profile(qos_class: str, reliable_depth: int = 10):
    """The rclpy QoS of a topic class of ``nerfdyn_sim.messages`` (SENSOR, RELIABLE or LATCHED)."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    from nerfdyn_sim import messages as m

    if qos_class == m.SENSOR:
        return qos_profile_sensor_data
    if qos_class == m.LATCHED:
        return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    if qos_class == m.RELIABLE:
        return QoSProfile(depth=reliable_depth, reliability=ReliabilityPolicy.RELIABLE)
    raise ValueError(f'unknown QoS class {qos_class!r}')
