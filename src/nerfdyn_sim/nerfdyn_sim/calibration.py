"""The calibration YAML that ``sim_node`` writes and downstream nodes load.

Format (one entry per camera; the same file describes a real cell)::

    frame_id: world
    cameras:
      - name: cam0
        image_topic: /cam0/image_raw
        camera_info_topic: /cam0/camera_info
        width: 64
        height: 64
        K: [fx, 0, cx, 0, fy, cy, 0, 0, 1]      # row-major 3x3, OpenCV pixel-center convention
        world_from_camera:                      # camera optical frame (x right, y down, z forward)
          translation: [x, y, z]                # meters, in frame_id
          rotation: [qx, qy, qz, qw]            # unit quaternion

``nerfdyn_perception`` validates and loads it; this module writes it and reads it back for the
sim package's own tools (dataset reader), without any validation beyond shapes.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

from nerfdyn_sim.cameras import PinholeCamera, matrix_from_quaternion, quaternion_from_matrix
from nerfdyn_sim.messages import WORLD_FRAME, camera_info_topic, image_topic


def calibration_dict(cameras: list[PinholeCamera], frame_id: str = WORLD_FRAME) -> dict:
    entries = []
    for c in cameras:
        T = c.world_from_camera
        entries.append({
            'name': c.name,
            'image_topic': image_topic(c.name),
            'camera_info_topic': camera_info_topic(c.name),
            'width': int(c.width),
            'height': int(c.height),
            'K': [float(v) for v in c.K.reshape(-1)],
            'world_from_camera': {
                'translation': [float(v) for v in T[:3, 3]],
                'rotation': [float(v) for v in quaternion_from_matrix(T[:3, :3])],
            },
        })
    return {'frame_id': frame_id, 'cameras': entries}


def calibration_yaml(cameras: list[PinholeCamera], frame_id: str = WORLD_FRAME) -> str:
    return yaml.safe_dump(calibration_dict(cameras, frame_id), sort_keys=False)


def write_calibration(path: str | os.PathLike, cameras: list[PinholeCamera], frame_id: str = WORLD_FRAME) -> Path:
    """Write atomically (readers never see a half-written file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + '.tmp')
    tmp.write_text(calibration_yaml(cameras, frame_id))
    os.replace(tmp, path)
    return path


def cameras_from_dict(d: dict) -> list[PinholeCamera]:
    cams = []
    for e in d['cameras']:
        T = np.eye(4)
        T[:3, :3] = matrix_from_quaternion(e['world_from_camera']['rotation'])
        T[:3, 3] = e['world_from_camera']['translation']
        cams.append(PinholeCamera(e['name'], int(e['width']), int(e['height']),
                                  np.array(e['K'], dtype=np.float64).reshape(3, 3), T))
    return cams


def default_calibration_path() -> Path:
    """Where sim_node writes the calibration by default: ``$ROS_HOME/nerfdyn/calibration.yaml``."""
    ros_home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    return Path(ros_home) / 'nerfdyn' / 'calibration.yaml'
