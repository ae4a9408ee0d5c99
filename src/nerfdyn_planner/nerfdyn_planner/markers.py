"""``/nerfdyn/markers``: what planner_node believes and intends, as visualization_msgs/MarkerArray for RViz
and Foxglove (message types only, no rclpy).

One array per planning cycle, frame ``world``, led by a DELETEALL (objects that left the view vanish).
Namespaces: ``goals`` (a flat translucent box per goal region, the object's color), ``plan`` (the current
plan's pusher path, a line strip at push height), ``centers`` (a sphere per object center of mass the
cycle planned from) with ``center_labels`` (their names), ``command`` (the last pusher command, a
cylinder of the pusher's radius).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from nerfdyn_common.cell import PUSH_HEIGHT, PUSHER_RADIUS

GOALS, PLAN, CENTERS, LABELS, COMMAND = 'goals', 'plan', 'centers', 'center_labels', 'command'
GOAL_THICKNESS = 0.002     # m: the goal boxes lie flat on the table
CENTER_DIAMETER = 0.015
PUSHER_DIAMETER = 2 * PUSHER_RADIUS
GRAY = (0.6, 0.6, 0.6)


def _color(rgb: Sequence[float] | None, alpha: float) -> ColorRGBA:
    r, g, b = rgb if rgb is not None else GRAY
    return ColorRGBA(r=float(r), g=float(g), b=float(b), a=float(alpha))


def _marker(header: Header, ns: str, mid: int, kind: int, xyz: Sequence[float], scale: Sequence[float],
            color: ColorRGBA) -> Marker:
    m = Marker(header=header, ns=ns, id=mid, type=kind, action=Marker.ADD, color=color)
    m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in xyz)
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = (float(v) for v in scale)
    return m


def planner_markers(stamp: Time, frame_id: str, goals: Mapping, colors: Mapping[str, Sequence[float] | None], *,
                    plan_path: np.ndarray | None = None, centers: Mapping[str, Sequence[float]] | None = None,
                    command: Sequence[float] | None = None, push_height: float = PUSH_HEIGHT) -> MarkerArray:
    """The MarkerArray of one cycle.

    Args:
        goals: object name -> ``tasks.GoalRegion``; colors: object name -> (r, g, b) in 0..1 (or None).
        plan_path: (n, 2) predicted pusher xy of the current plan; centers: name -> (3,) center of mass;
        command: (3,) the last pusher command.
    """
    header = Header(stamp=stamp, frame_id=frame_id)
    out = [Marker(header=header, action=Marker.DELETEALL)]
    for k, (name, g) in enumerate(goals.items()):
        out.append(_marker(header, GOALS, k, Marker.CUBE, ((g.xmin + g.xmax) / 2, (g.ymin + g.ymax) / 2,
                                                            GOAL_THICKNESS / 2),
                           (g.xmax - g.xmin, g.ymax - g.ymin, GOAL_THICKNESS), _color(colors.get(name), 0.35)))
    if plan_path is not None and len(plan_path) >= 2:
        line = _marker(header, PLAN, 0, Marker.LINE_STRIP, (0.0, 0.0, 0.0), (0.004, 0.0, 0.0),
                       _color((1.0, 1.0, 1.0), 0.9))
        line.points = [Point(x=float(x), y=float(y), z=float(push_height)) for x, y in np.asarray(plan_path)]
        out.append(line)
    for k, (name, c) in enumerate((centers or {}).items()):
        out.append(_marker(header, CENTERS, k, Marker.SPHERE, c, (CENTER_DIAMETER,) * 3, _color(colors.get(name), 1.0)))
        label = _marker(header, LABELS, k, Marker.TEXT_VIEW_FACING, (c[0], c[1], float(c[2]) + 0.04),
                        (0.0, 0.0, 0.02), _color((1.0, 1.0, 1.0), 1.0))
        label.text = name
        out.append(label)
    if command is not None:
        out.append(_marker(header, COMMAND, 0, Marker.CYLINDER, command, (PUSHER_DIAMETER, PUSHER_DIAMETER, 0.01),
                           _color((1.0, 0.0, 0.0), 0.8)))
    return MarkerArray(markers=out)
