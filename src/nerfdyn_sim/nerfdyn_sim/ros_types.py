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
