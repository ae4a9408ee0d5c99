"""What the cell publishes at one instant, as (topic, CDR bytes) pairs.

``sim_node`` publishes these over DDS and ``datagen`` writes them into bags: one function, so the
two can never drift apart.
"""

from __future__ import annotations

import numpy as np
import yaml

from nerfdyn_common import messages as m
from nerfdyn_sim.cell import PushingCell, Scene
from nerfdyn_sim.palette import OBJECT_COLORS, PUSHER_COLOR


def camera_messages(cell: PushingCell, images: np.ndarray, stamp_ns: int) -> list[tuple[str, bytes]]:
    """Image and camera_info of every camera, all with the same stamp."""
    out = []
    for cam, rgb in zip(cell.cameras, images, strict=True):
        out.append((m.image_topic(cam.name), m.serialize(m.image_msg(rgb, stamp_ns, m.optical_frame(cam.name)))))
        out.append((m.camera_info_topic(cam.name), m.serialize(m.camera_info_msg(cam, stamp_ns))))
    return out


def ground_truth_messages(cell: PushingCell, stamp_ns: int) -> list[tuple[str, bytes]]:
    """Ground-truth object and pusher poses (evaluation only; planners never read them)."""
    return [
        (m.OBJECT_POSES_TOPIC, m.serialize(m.pose_array_msg(cell.object_poses(), stamp_ns))),
        (m.PUSHER_POSE_TOPIC, m.serialize(m.pose_stamped_msg(cell.pusher_pose(), stamp_ns))),
    ]


def command_message(position: np.ndarray, stamp_ns: int) -> tuple[str, bytes]:
    return m.CMD_POSE_TOPIC, m.serialize(m.pose_stamped_msg(np.asarray(position), stamp_ns))


def scene_message(scene: Scene, stamp_ns: int) -> tuple[str, bytes]:
    """The scene description (object names, roles, colors, sizes) as YAML on ``/sim/scene``."""
    doc = {'stamp_ns': int(stamp_ns), **scene.to_dict()}
    return m.SCENE_TOPIC, m.serialize(m.string_msg(yaml.safe_dump(doc, sort_keys=False)))


def palette_object_table() -> list[dict]:
    """The sim palette as an object table (label order: pusher first, then the object hues)."""
    rows = [{'name': PUSHER_COLOR.name, 'role': 'pusher', 'rgb': list(PUSHER_COLOR.rgb)}]
    rows += [{'name': c.name, 'role': 'object', 'rgb': list(c.rgb)} for c in OBJECT_COLORS]
    return rows
