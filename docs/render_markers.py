"""Top view of planner_node's /nerfdyn/markers from a bag: ``python docs/render_markers.py BAG OUT.png``.

Takes the last MarkerArray in the bag (``record --markers``) and draws, on the 40 x 40 cm workspace, the
goal regions, the plan's pusher path, the object centers with their names and the pusher command, in the
markers' own colors.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt
from matplotlib.patches import Circle, Rectangle
from rclpy.serialization import deserialize_message
from visualization_msgs.msg import Marker, MarkerArray

from nerfdyn_common.dataset import iter_messages
from nerfdyn_common.messages import MARKERS_TOPIC


def last_markers(bag: Path) -> MarkerArray:
    data = None
    for msg in iter_messages(bag):
        if msg.topic == MARKERS_TOPIC:
            data = msg.data
    if data is None:
        raise SystemExit(f'{bag}: no {MARKERS_TOPIC} (record it with record --markers)')
    return deserialize_message(bytes(data), MarkerArray)


def draw(markers: MarkerArray, out: Path, half: float = 0.2) -> None:
    fig, ax = plt.subplots(figsize=(5, 5), dpi=120)
    ax.set_facecolor('0.15')
    for m in markers.markers:
        rgba = (m.color.r, m.color.g, m.color.b, m.color.a)
        x, y = m.pose.position.x, m.pose.position.y
        if m.type == Marker.CUBE:
            ax.add_patch(Rectangle((x - m.scale.x / 2, y - m.scale.y / 2), m.scale.x, m.scale.y, color=rgba))
        elif m.type == Marker.LINE_STRIP:
            ax.plot([p.x for p in m.points], [p.y for p in m.points], '-', color=rgba, lw=1.5, label='plan')
        elif m.type == Marker.SPHERE:
            ax.add_patch(Circle((x, y), m.scale.x / 2, color=rgba))
        elif m.type == Marker.TEXT_VIEW_FACING:
            ax.annotate(m.text, (x, y), xytext=(0, 8), textcoords='offset points', ha='center', color='white',
                        fontsize=8)
        elif m.type == Marker.CYLINDER:
            ax.add_patch(Circle((x, y), m.scale.x / 2, fill=False, ec=rgba, lw=2, label='pusher command'))
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_aspect('equal')
    ax.set_xlabel('x (m, world)')
    ax.set_ylabel('y (m, world)')
    ax.set_title(f'{MARKERS_TOPIC}: goals, plan, object centers, command', fontsize=9)
    ax.legend(loc='lower right', fontsize=7)
    fig.tight_layout()
    fig.savefig(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('bag', type=Path)
    p.add_argument('out', type=Path)
    args = p.parse_args(argv)
    draw(last_markers(args.bag), args.out)
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
