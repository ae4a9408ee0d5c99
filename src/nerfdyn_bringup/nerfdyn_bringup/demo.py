"""``demo``: the planning demo as a ROS 2 graph (the main job, ``make demo``).

    demo [--task FILE] [--timeout S] [--out DIR] [--image-size N] [--camera cam0] [--fps F]
         [--domain-id D] [--discovery-range RANGE] [name:=value ...]

Starts ``sim_node``, ``mask_node``, ``model_node`` and ``planner_node`` as separate processes with the
pip launcher (``launch nerfdyn_bringup sim_demo.launch.yaml``, in its own process group, its output in
``<out>/launch.log`` and one log per node in ``<out>/logs/``) on the box-sorting task (default: the
planner's packaged ``two_box_sorting.yaml``, which sim_node builds as its scene and planner_node plans).
A monitor node in this process watches the graph, shows one progress line (elapsed time, pushes,
planner state, goal objects inside their regions) and records frames: the chosen camera's image with the
goal regions and the planned pusher path projected into it, next to the model's rendering of its belief
(``/nerfdyn/render``). The demo ends when every goal object's ground-truth center has been inside its
region for ``--hold`` seconds, when the planner reports done, when the planner gave up, or on timeout;
the launcher is then stopped with SIGINT (it stops the nodes). Ground truth (``/sim/object_poses``,
``/sim/scene``) is read here for the success check only; it never feeds the planner.

Writes into ``--out`` (default ``reports/demo/<YYYYmmdd-HHMMSS>``): ``report.json``, ``demo.gif``,
``final.png``, ``launch.log``, ``logs/`` (per node) and ``ros_home/`` (the graph's ROS_HOME: calibration,
ROS logs). Extra ``name:=value`` arguments go to the launch file (e.g. ``seed:=3``,
``params_file:=my.yaml``).

Exit status: 0 solved, 1 not solved (timeout, planner gave up, a node died, Ctrl-C), 2 start-up error
(bad arguments, the graph did not come up).

The pure parts (argument parsing, projection and drawing, frame composition, message counting, the end
rules, the report) need no ROS graph; ``Monitor`` and ``Demo`` are the rclpy/process side.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import json
import math
import os
import platform
import random
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from nerfdyn_common.calibration import Calibration, CalibrationError, PinholeCamera, load_calibration
from nerfdyn_planner.tasks import GoalRegion, Task, TaskError, load_task

EXIT_SOLVED, EXIT_FAILED, EXIT_STARTUP = 0, 1, 2
DEFAULT_TASK = 'two_box_sorting.yaml'
DEFAULT_TIMEOUT_S = 900.0
DEFAULT_STARTUP_TIMEOUT_S = 300.0
DEFAULT_HOLD_S = 2.0
GIVE_UP_AFTER_S = 20.0          # planner stuck on "replan budget spent" this long: it gave up
SIM_CAMERAS = ('cam0', 'cam1', 'cam2', 'cam3')
DISCOVERY_RANGES = ('LOCALHOST', 'SUBNET', 'OFF', 'SYSTEM_DEFAULT')
PLANNER_STATUS = 'planner_node'
REPLAN_BUDGET_SPENT = 'replan budget spent'
CAPTION_HEIGHT = 28
DOMAIN_ID_RANGE = (1, 101)      # ids whose Fast DDS ports stay below the ephemeral range on Linux
RENDER_TOPIC = '/nerfdyn/render'
PLAN_TOPIC = '/nerfdyn/plan'
CMD_TOPIC = '/pusher/cmd_pose'
LATENTS_TOPIC = '/nerfdyn/latents'
CENTERS_TOPIC = '/nerfdyn/object_centers'
DIAGNOSTICS_TOPIC = '/diagnostics'
OBJECT_POSES_TOPIC = '/sim/object_poses'
SCENE_TOPIC = '/sim/scene'

# Who publishes what (for the per-node message rates of the report).
NODE_TOPICS: dict[str, tuple[str, ...]] = {
    'sim_node': tuple(f'/{c}/image_raw' for c in SIM_CAMERAS) + (OBJECT_POSES_TOPIC,),
    'mask_node': tuple(f'/{c}/object_labels' for c in SIM_CAMERAS),
    'model_node': (LATENTS_TOPIC, CENTERS_TOPIC, RENDER_TOPIC),
    'planner_node': (PLAN_TOPIC, CMD_TOPIC),
}


# ================================================================================================ arguments
def default_task_path() -> Path:
    """share/nerfdyn_planner/config/tasks/two_box_sorting.yaml (or the source tree's copy)."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory('nerfdyn_planner')) / 'config' / 'tasks' / DEFAULT_TASK)
    except (ImportError, LookupError, ValueError):
        pass
    candidates.append(Path(__file__).resolve().parents[2] / 'nerfdyn_planner' / 'config' / 'tasks' / DEFAULT_TASK)
    return next((c for c in candidates if c.is_file()), candidates[0])


def default_out_dir(now: datetime.datetime | None = None) -> Path:
    return Path('reports') / 'demo' / (now or datetime.datetime.now()).strftime('%Y%m%d-%H%M%S')


def _positive(kind: type, what: str, upper: float | None = None) -> Callable[[str], Any]:
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{what}: expected a number, got {text!r}') from None
        if not (value > 0 and math.isfinite(value)) or (upper is not None and value > upper):
            bound = f' and at most {upper:g}' if upper is not None else ''
            raise argparse.ArgumentTypeError(f'{what}: must be positive{bound}, got {text!r}')
        return value
    return parse


def _domain_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected an integer, got {text!r}') from None
    if not 0 <= value <= 232:
        raise argparse.ArgumentTypeError(f'ROS_DOMAIN_ID must be in 0..232, got {value}')
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='demo', formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The planning demo: sim_node, mask_node, model_node and planner_node as separate processes '
                    '(sim_demo.launch.yaml) on a box-sorting task, until it is solved or the time limit; writes '
                    'report.json, demo.gif and final.png.',
        epilog='extra name:=value arguments are passed to sim_demo.launch.yaml (e.g. seed:=3 params_file:=FILE).\n'
               'exit status: 0 solved, 1 not solved (timeout, planner gave up, a node died, Ctrl-C), 2 start-up '
               'error')
    p.add_argument('--task', type=Path, default=None,
                   help=f'task YAML with an initial scene (default: nerfdyn_planner\'s config/tasks/{DEFAULT_TASK})')
    p.add_argument('--timeout', type=_positive(float, '--timeout'), default=DEFAULT_TIMEOUT_S, metavar='S',
                   help=f'give up after this many seconds, start-up included (default {DEFAULT_TIMEOUT_S:g})')
    p.add_argument('--startup-timeout', type=_positive(float, '--startup-timeout'), default=DEFAULT_STARTUP_TIMEOUT_S,
                   metavar='S', help='start-up error when planner_node has not reported within this many seconds '
                                     f'(default {DEFAULT_STARTUP_TIMEOUT_S:g})')
    p.add_argument('--out', type=Path, default=None, metavar='DIR',
                   help='report folder (default reports/demo/<YYYYmmdd-HHMMSS>); must not hold a report.json yet')
    p.add_argument('--image-size', type=_positive(int, '--image-size', 4096), default=128, metavar='N',
                   help='sim camera images are N x N pixels (default 128; the model resizes to its own input)')
    p.add_argument('--rate', type=_positive(float, '--rate', 120.0), default=10.0, metavar='HZ',
                   help='sim camera frame rate (default 10)')
    p.add_argument('--camera', default='cam0', help='camera shown in the frames (default cam0)')
    p.add_argument('--fps', type=_positive(float, '--fps', 30.0), default=2.0,
                   help='frames recorded per second at most (default 2)')
    p.add_argument('--frame-height', type=_positive(int, '--frame-height', 2048), default=384, metavar='PX',
                   help='height of the camera and render panels in the frames (default 384)')
    p.add_argument('--max-frames', type=_positive(int, '--max-frames', 100000), default=300, metavar='N',
                   help='GIF frames kept at most: beyond, every other frame is dropped (default 300)')
    p.add_argument('--gif-frame-ms', type=_positive(int, '--gif-frame-ms', 10000), default=150, metavar='MS',
                   help='display time of one GIF frame (default 150; the caption has the real time)')
    p.add_argument('--hold', type=_positive(float, '--hold'), default=DEFAULT_HOLD_S, metavar='S',
                   help=f'success must hold this many seconds (default {DEFAULT_HOLD_S:g})')
    p.add_argument('--domain-id', type=_domain_id, default=None, metavar='D',
                   help='ROS_DOMAIN_ID of the graph (default: $ROS_DOMAIN_ID if set, else a random unused-looking id)')
    p.add_argument('--discovery-range', type=str.upper, choices=DISCOVERY_RANGES, default=None,
                   help='ROS_AUTOMATIC_DISCOVERY_RANGE of the graph (default: $ROS_AUTOMATIC_DISCOVERY_RANGE if set, '
                        'else LOCALHOST: nothing leaves the machine)')
    p.add_argument('launch_args', nargs='*', metavar='name:=value', help='more sim_demo.launch.yaml arguments')
    return p


RESERVED_LAUNCH_ARGS = ('task', 'image_width', 'image_height', 'rate_hz')


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse and check the command line (argparse exits with status 2 on an error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    for item in args.launch_args:
        name, sep, _ = item.partition(':=')
        if not sep or not re.fullmatch(r'[A-Za-z_][A-Za-z0-9_]*', name):
            parser.error(f'launch arguments are name:=value, got {item!r}')
        if name in RESERVED_LAUNCH_ARGS:
            option = {'task': '--task', 'rate_hz': '--rate'}.get(name, '--image-size')
            parser.error(f'{name}:= is set by the demo; use {option}')
    if not re.fullmatch(r'[A-Za-z_][A-Za-z0-9_]*', args.camera):
        parser.error(f'--camera: expected a camera name like cam0, got {args.camera!r}')
    args.task = (args.task or default_task_path()).expanduser().resolve()
    args.out = (args.out or default_out_dir()).expanduser().resolve()
    return args


# ================================================================================================ the graph
def domain_ports(domain_id: int) -> tuple[int, int]:
    """The RTPS well-known ports of a domain (multicast discovery, participant 0's unicast discovery)."""
    base = 7400 + 250 * domain_id
    return base, base + 10


def _udp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(('0.0.0.0', port))
        except OSError:
            return False
    return True


def choose_domain_id(env: Mapping[str, str], requested: int | None = None, rng: random.Random | None = None,
                     in_use: Callable[[int], bool] | None = None, tries: int = 50) -> int:
    """``requested``, else ``$ROS_DOMAIN_ID``, else a random id in 1..101 whose participant-0 port is free.

    "Free" is a hint, not a lock: a participant of another graph on this machine binds that port.
    """
    if requested is not None:
        return requested
    if env.get('ROS_DOMAIN_ID', '').strip():
        return int(env['ROS_DOMAIN_ID'])
    rng = rng or random.Random()
    in_use = in_use or (lambda d: not _udp_port_free(domain_ports(d)[1]))
    lo, hi = DOMAIN_ID_RANGE
    candidate = rng.randint(lo, hi)
    for _ in range(tries):
        if not in_use(candidate):
            return candidate
        candidate = rng.randint(lo, hi)
    return candidate


def graph_env(base: Mapping[str, str], domain_id: int, discovery_range: str, ros_home: Path) -> dict[str, str]:
    """The environment of the graph's processes (and of the monitor)."""
    env = dict(base)
    env.update({
        'ROS_DOMAIN_ID': str(domain_id),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': discovery_range,
        'ROS_HOME': str(ros_home),
        'PYTHONUNBUFFERED': '1',
        'RCUTILS_LOGGING_BUFFERED_STREAM': '0',
    })
    return env


def launch_command(launcher: str, args: argparse.Namespace, log_dir: Path) -> list[str]:
    n = args.image_size
    # Options before the target: the launcher's argparse takes the file and name:=value items as one list.
    return [launcher, '--log-dir', str(log_dir), 'nerfdyn_bringup', 'sim_demo.launch.yaml', f'task:={args.task}',
            f'image_width:={n}', f'image_height:={n}', f'rate_hz:={float(args.rate)!r}', *args.launch_args]


_STARTED_RE = re.compile(r'^\[launch\] started (\S+) \(pid (\d+)\)', re.M)


def started_processes(launch_log: str) -> dict[str, int]:
    """label -> pid of what the launcher says it started (``[launch] started sim_node (pid 123): ...``)."""
    return {m.group(1): int(m.group(2)) for m in _STARTED_RE.finditer(launch_log)}


# ================================================================================================ geometry
def region_corners(region: GoalRegion, z: float = 0.0) -> np.ndarray:
    """(4, 3) the rectangle's corners on the table, in drawing order."""
    return np.array([[region.xmin, region.ymin, z], [region.xmax, region.ymin, z],
                     [region.xmax, region.ymax, z], [region.xmin, region.ymax, z]], dtype=np.float64)


def project_to_display(camera: PinholeCamera, points: np.ndarray, width: int, height: int,
                       ) -> tuple[np.ndarray, np.ndarray]:
    """World points -> (N, 2) pixels (u, v) in the camera image resized to ``width`` x ``height``, and
    (N,) whether each lies in front of the camera with finite coordinates."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=bool)
    uv, depth = camera.scaled(width, height).project(pts)
    ok = (depth > 1e-6) & np.all(np.isfinite(uv), axis=1)
    return uv, ok


def object_color(name: str) -> tuple[int, int, int]:
    """0..255 RGB of a palette object (white for names the palette lacks)."""
    from nerfdyn_sim.palette import OBJECT_COLORS, PUSHER_COLOR

    for c in (*OBJECT_COLORS, PUSHER_COLOR):
        if c.name == name:
            return tuple(round(255 * v) for v in c.rgb)
    return (255, 255, 255)


_SHIFT = 4   # cv2 sub-pixel bits


def _fixed(uv: np.ndarray) -> np.ndarray:
    # OpenCV draws pixel centers at integer coordinates, as the calibration's convention.
    return np.round(np.asarray(uv) * (1 << _SHIFT)).astype(np.int32)


def draw_polyline(img: np.ndarray, uv: np.ndarray, color, closed: bool, thickness: int = 2) -> None:
    if len(uv) >= 2:
        cv2.polylines(img, [_fixed(uv).reshape(-1, 1, 2)], closed, color, thickness, cv2.LINE_AA, _SHIFT)


def annotate_camera(image: np.ndarray, camera: PinholeCamera, task: Task | None,
                    plan: np.ndarray | None = None, centers: Sequence[tuple[str, np.ndarray]] = ()) -> np.ndarray:
    """Draw on an (H, W, 3) RGB image (already resized for display) of ``camera``: each goal region (its
    rectangle on the table, in its object's color), the planned pusher path (white, (N, 3) world points,
    a dot where it starts) and the model's object centers (crosses). Returns the image (drawn in place)."""
    h, w = image.shape[:2]
    if task is not None:
        for name, region in task.goals.items():
            uv, ok = project_to_display(camera, region_corners(region), w, h)
            if ok.all():
                color = object_color(name)
                draw_polyline(image, uv, (0, 0, 0), True, 4)
                draw_polyline(image, uv, color, True, 2)
    if plan is not None and len(plan):
        uv, ok = project_to_display(camera, plan, w, h)
        uv = uv[ok]
        draw_polyline(image, uv, (0, 0, 0), False, 4)
        draw_polyline(image, uv, (255, 255, 255), False, 2)
        if len(uv):
            cv2.circle(image, tuple(_fixed(uv[0])), 4 << _SHIFT, (255, 255, 255), -1, cv2.LINE_AA, _SHIFT)
    for name, xyz in centers:
        uv, ok = project_to_display(camera, np.asarray(xyz, dtype=np.float64)[None], w, h)
        if ok[0]:
            u, v = _fixed(uv[0])
            r = 6 << _SHIFT
            for a, b in (((u - r, v), (u + r, v)), ((u, v - r), (u, v + r))):
                cv2.line(image, a, b, (0, 0, 0), 4, cv2.LINE_AA, _SHIFT)
                cv2.line(image, a, b, object_color(name), 2, cv2.LINE_AA, _SHIFT)
    return image


# ================================================================================================ frames
def resize_to_height(image: np.ndarray, height: int) -> np.ndarray:
    """Nearest-neighbour resize of an (H, W, 3) image to ``height`` rows (aspect kept)."""
    h, w = image.shape[:2]
    width = max(1, round(w * height / h))
    if (h, w) == (height, width):
        return image.copy()
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_NEAREST)


def placeholder(height: int, width: int, text: str) -> np.ndarray:
    img = np.full((height, width, 3), 40, dtype=np.uint8)
    put_text(img, text, (10, height // 2), 0.5)
    return img


def put_text(img: np.ndarray, text: str, org: tuple[int, int], scale: float, color=(255, 255, 255)) -> None:
    """Text at ``org`` (left, baseline), shrunk to fit the image's width."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    avail = img.shape[1] - org[0] - 4
    (tw, _), _ = cv2.getTextSize(text, font, scale, 1)
    if tw > avail > 0:
        scale *= avail / tw
    cv2.putText(img, text, org, font, scale, color, 1, cv2.LINE_AA)


TITLE_HEIGHT = 24


def put_title(img: np.ndarray, text: str) -> None:
    """White text on a darkened band across the top ``TITLE_HEIGHT`` rows (readable on any background)."""
    band = img[:TITLE_HEIGHT]
    band[...] = (band.astype(np.uint16) * 3 // 10).astype(np.uint8)
    put_text(img, text, (8, TITLE_HEIGHT - 7), 0.5)


def compose_frame(camera_panel: np.ndarray, render: np.ndarray | None, caption: str, height: int,
                  camera_title: str = 'camera', render_title: str = 'model render (belief)') -> np.ndarray:
    """One frame: the camera panel (already ``height`` high) and the render resized (nearest) to the same
    height side by side, a caption bar of ``CAPTION_HEIGHT`` rows below. (height + bar, W, 3) uint8 RGB."""
    if camera_panel.shape[0] != height:
        camera_panel = resize_to_height(camera_panel, height)
    right = resize_to_height(render, height) if render is not None else \
        placeholder(height, height, f'waiting for {RENDER_TOPIC}')
    put_title(camera_panel, camera_title)
    put_title(right, render_title)
    top = np.concatenate([camera_panel, right], axis=1)
    bar = np.zeros((CAPTION_HEIGHT, top.shape[1], 3), dtype=np.uint8)
    put_text(bar, caption, (8, CAPTION_HEIGHT - 9), 0.55)
    return np.ascontiguousarray(np.concatenate([top, bar], axis=0))


def short_state(state: str | None, reason: str = '', width: int = 48) -> str:
    if not state:
        return 'starting'
    text = f'{state}: {reason}' if reason else state
    return text if len(text) <= width else text[:width - 3] + '...'


def status_text(elapsed: float, pushes: int, planner: str, inside: int | None, goals: int) -> str:
    """'t 12.3 s | pushes 4 | planner executing: ... | in goal 1/2' (the caption and the progress line)."""
    goal = f'{inside}/{goals}' if inside is not None else f'?/{goals}'
    return f't {elapsed:6.1f} s | pushes {pushes} | planner {planner} | in goal {goal}'


class FrameRecorder:
    """Frames for the GIF, at most ``fps`` a second and at most ``max_frames`` (then every other frame is
    dropped and the interval doubles), kept PNG-encoded in memory."""

    def __init__(self, fps: float, max_frames: int):
        self.interval = 1.0 / fps
        self.max_frames = max(2, int(max_frames))
        self.frames: list[tuple[float, bytes]] = []
        self.next_t = -math.inf
        self.shape: tuple[int, ...] | None = None

    def due(self, t: float) -> bool:
        return t >= self.next_t

    def add(self, t: float, frame: np.ndarray) -> None:
        ok, png = cv2.imencode('.png', cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        if not ok:
            return
        self.shape = frame.shape
        self.frames.append((t, png.tobytes()))
        self.next_t = t + self.interval
        if len(self.frames) > self.max_frames:
            self.frames = self.frames[::2]
            self.interval *= 2

    def write_gif(self, path: Path, frame_ms: int, last: np.ndarray | None = None, last_ms: int = 2000) -> int:
        """Write the GIF (plus ``last`` shown ``last_ms``); returns the number of frames written."""
        from PIL import Image

        images = [Image.open(io.BytesIO(png)).convert('RGB') for _, png in self.frames]
        durations = [frame_ms] * len(images)
        if last is not None:
            images.append(Image.fromarray(last))
            durations.append(last_ms)
        if not images:
            return 0
        size = images[0].size
        images = [im if im.size == size else im.resize(size, Image.NEAREST) for im in images]
        images[0].save(path, save_all=True, append_images=images[1:], duration=durations, loop=0, disposal=1)
        return len(images)


def save_png(path: Path, frame: np.ndarray) -> None:
    cv2.imwrite(str(path), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))


# ================================================================================================ ground truth
def scene_object_names(scene_yaml: str) -> list[str]:
    """The object names of a ``/sim/scene`` message, in ``/sim/object_poses`` order (pusher excluded)."""
    doc = yaml.safe_load(scene_yaml)
    if not isinstance(doc, dict) or not isinstance(doc.get('objects'), list):
        raise ValueError('/sim/scene: expected a mapping with an objects list')
    return [str(o['name']) for o in doc['objects']]


def ground_truth_centers(names: Sequence[str], positions: np.ndarray) -> dict[str, np.ndarray]:
    """name -> (3,) center, from the scene's names and the (N, 3) poses of ``/sim/object_poses``."""
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(names) != len(positions):
        raise ValueError(f'{len(names)} scene objects but {len(positions)} poses')
    return {n: positions[i].copy() for i, n in enumerate(names)}


def goals_inside(task: Task, centers: Mapping[str, np.ndarray]) -> dict[str, bool]:
    """Goal object name -> whether its center is inside its region (missing = outside)."""
    return {n: bool(n in centers and r.contains(np.asarray(centers[n])[:2])) for n, r in task.goals.items()}


class SuccessTracker:
    """How long ``Task.solved`` has held without a break, and when it first held."""

    def __init__(self, task: Task):
        self.task = task
        self.since: float | None = None
        self.first: float | None = None
        self.inside: dict[str, bool] = {}
        self.centers: dict[str, np.ndarray] = {}

    def update(self, t: float, centers: Mapping[str, np.ndarray]) -> bool:
        self.centers = {k: np.asarray(v, dtype=np.float64) for k, v in centers.items()}
        self.inside = goals_inside(self.task, self.centers)
        solved = self.task.solved(self.centers)
        if solved:
            if self.since is None:
                self.since = t
            if self.first is None:
                self.first = t
        else:
            self.since = None
        return solved

    @property
    def solved(self) -> bool:
        return self.since is not None

    def held_for(self, t: float) -> float:
        return 0.0 if self.since is None else max(0.0, t - self.since)

    @property
    def inside_count(self) -> int | None:
        return sum(self.inside.values()) if self.inside else None


# ================================================================================================ counting
@dataclass
class _Count:
    n: int = 0
    first: float = math.nan
    last: float = math.nan


class MessageCounter:
    """Messages per key (a topic, or a diagnostics status name) with first and last arrival times."""

    def __init__(self):
        self.counts: dict[str, _Count] = {}

    def add(self, key: str, t: float) -> None:
        c = self.counts.setdefault(key, _Count())
        if c.n == 0:
            c.first = t
        c.n += 1
        c.last = t

    def count(self, key: str) -> int:
        c = self.counts.get(key)
        return c.n if c else 0

    def rate(self, key: str) -> float:
        """Hz between the first and the last message ((n - 1) / span; 0 below two messages)."""
        c = self.counts.get(key)
        if c is None or c.n < 2 or not c.last > c.first:
            return 0.0
        return (c.n - 1) / (c.last - c.first)

    def summary(self, keys: Iterable[str] = ()) -> dict[str, dict[str, float]]:
        """key -> {count, rate_hz, first_s, last_s}: every key seen, plus ``keys`` (0 when never seen)."""
        out = {}
        for key in sorted({*self.counts, *keys}):
            c = self.counts.get(key, _Count())
            out[key] = {'count': c.n, 'rate_hz': round(self.rate(key), 3),
                        'first_s': None if math.isnan(c.first) else round(c.first, 3),
                        'last_s': None if math.isnan(c.last) else round(c.last, 3)}
        return out


def counted_topics(cameras: Iterable[str] = SIM_CAMERAS) -> list[str]:
    cams = list(dict.fromkeys(cameras))
    return ([f'/{c}/image_raw' for c in cams] + [f'/{c}/object_labels' for c in cams]
            + [LATENTS_TOPIC, CENTERS_TOPIC, RENDER_TOPIC, PLAN_TOPIC, CMD_TOPIC, DIAGNOSTICS_TOPIC,
               OBJECT_POSES_TOPIC, SCENE_TOPIC])


def rates_by_node(topics: Mapping[str, Mapping[str, float]], diagnostics: Mapping[str, Mapping[str, float]],
                  ) -> dict[str, dict[str, float]]:
    """node -> {topic or 'diagnostics[status]': Hz} for the nodes of the graph."""
    out: dict[str, dict[str, float]] = {}
    for node, names in NODE_TOPICS.items():
        rates = {t: topics[t]['rate_hz'] for t in names if t in topics}
        for status, s in diagnostics.items():
            if status == node or status.startswith(node + ':'):
                rates[f'/diagnostics[{status}]'] = s['rate_hz']
        out[node] = rates
    return out


# ================================================================================================ ending
@dataclass(frozen=True)
class Outcome:
    success: bool
    reason: str
    exit_code: int


def end_decision(*, elapsed: float, timeout: float, startup_timeout: float, hold_s: float, solved_for: float,
                 solved_now: bool, planner_ready: bool, planner_state: str | None, planner_reason: str,
                 planner_state_for: float, launcher_rc: int | None, interrupted: bool) -> Outcome | None:
    """Whether the demo ends now, and how (None: keep going). The order is the priority."""
    if interrupted:
        return Outcome(False, 'interrupted', EXIT_FAILED)
    if launcher_rc is not None:
        if launcher_rc == 2 or not planner_ready:
            return Outcome(False, f'the graph stopped during start-up (launcher exit code {launcher_rc})', EXIT_STARTUP)
        return Outcome(False, f'the graph stopped (launcher exit code {launcher_rc}): a node died', EXIT_FAILED)
    if solved_now and solved_for >= hold_s:
        return Outcome(True, f'solved: every goal object inside its region for {hold_s:g} s', EXIT_SOLVED)
    if planner_state == 'done' and planner_state_for >= hold_s:
        if solved_now:
            return Outcome(True, 'planner done; every goal object inside its region', EXIT_SOLVED)
        return Outcome(False, 'planner done, but the ground truth is not solved', EXIT_FAILED)
    if planner_state == 'waiting' and REPLAN_BUDGET_SPENT in planner_reason and planner_state_for >= GIVE_UP_AFTER_S:
        return Outcome(False, f'the planner gave up ({REPLAN_BUDGET_SPENT})', EXIT_FAILED)
    if not planner_ready and elapsed >= startup_timeout:
        return Outcome(False, f'start-up timeout: planner_node did not report within {startup_timeout:g} s',
                       EXIT_STARTUP)
    if elapsed >= timeout:
        return Outcome(False, f'timeout after {timeout:g} s', EXIT_FAILED)
    return None


# ================================================================================================ report
def _number(text: Any) -> Any:
    """'12' -> 12, '0.5' -> 0.5, anything else unchanged."""
    if not isinstance(text, str):
        return text
    try:
        return int(text)
    except ValueError:
        pass
    try:
        v = float(text)
    except ValueError:
        return text
    return v if math.isfinite(v) else text


def planner_summary(values: Mapping[str, str], planning_s: Sequence[float] = ()) -> dict[str, Any]:
    """The planner's last /diagnostics values, the headline ones first (typed)."""
    v = {k: _number(x) for k, x in values.items()}
    head = {
        'state': v.get('state'), 'reason': v.get('reason'),
        'commands_sent': v.get('commands_sent'), 'replans': v.get('replans'),
        'plans_published': v.get('plans_published'),
        'last_planning_seconds': v.get('last_planning_s'),
        'expansions_per_second': v.get('expansions_per_second'),
        'planning_seconds_seen': [round(float(s), 3) for s in planning_s],
        'planning_seconds_total_seen': round(float(sum(planning_s)), 3),
    }
    return {**head, 'diagnostics': v}


def machine_info() -> dict[str, Any]:
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {'cores': os.cpu_count(), 'usable_cores': usable, 'load_average': load,
            'platform': platform.platform(), 'python': platform.python_version(), 'hostname': platform.node()}


def _xy(c) -> list[float]:
    return [round(float(c[0]), 4), round(float(c[1]), 4)]


def build_report(*, outcome: Outcome, task: Task | None, task_path: Path, elapsed: float,
                 solved_at: float | None, first_push_at: float | None, planner_ready_at: float | None,
                 pushes: int, planner_values: Mapping[str, str], planning_s: Sequence[float],
                 topics: Mapping[str, Mapping], diagnostics: Mapping[str, Mapping],
                 final_centers: Mapping[str, np.ndarray], initial_centers: Mapping[str, np.ndarray],
                 command: Sequence[str], launch_cmd: Sequence[str], launcher_rc: int | None,
                 options: Mapping[str, Any], files: Mapping[str, str], machine: Mapping[str, Any],
                 ) -> dict[str, Any]:
    """The JSON report (plain types only)."""
    goals = {}
    if task is not None:
        for name, region in task.goals.items():
            c = final_centers.get(name)
            goals[name] = {
                'region': region.to_dict(),
                'final_center': None if c is None else _xy(c),
                'initial_center': None if initial_centers.get(name) is None else _xy(initial_centers[name]),
                'inside': bool(c is not None and region.contains(np.asarray(c)[:2])),
                'distance_to_region_m': None if c is None else round(float(region.distance(np.asarray(c)[:2])), 4),
            }
    return {
        'success': bool(outcome.success),
        'reason': outcome.reason,
        'exit_code': outcome.exit_code,
        'seconds_to_solve': None if solved_at is None or not outcome.success else round(solved_at, 2),
        'seconds_to_solve_from_first_push': None if solved_at is None or first_push_at is None
        or not outcome.success else round(solved_at - first_push_at, 2),
        'wall_seconds': round(elapsed, 2),
        'startup_seconds': None if planner_ready_at is None else round(planner_ready_at, 2),
        'first_push_s': None if first_push_at is None else round(first_push_at, 2),
        'pushes': int(pushes),
        'planner': planner_summary(planner_values, planning_s),
        'task': {'path': str(task_path), 'name': task.name if task else None, 'goals': goals},
        'final_centers': {k: _xy(v) for k, v in final_centers.items()},
        'topics': dict(topics),
        'diagnostics': dict(diagnostics),
        'rates_by_node_hz': rates_by_node(topics, diagnostics),
        'command': list(command),
        'launch_command': list(launch_cmd),
        'launcher_exit_code': launcher_rc,
        'options': dict(options),
        'machine': dict(machine),
        'files': dict(files),
    }


def summary_lines(report: Mapping[str, Any]) -> list[str]:
    p = report['planner']
    lines = [f'demo: {"SOLVED" if report["success"] else "NOT SOLVED"} ({report["reason"]}) after '
             f'{report["wall_seconds"]:.1f} s' + (f', solved at {report["seconds_to_solve"]:.1f} s'
                                                  if report['seconds_to_solve'] is not None else '')]
    if p['state'] is None:
        lines.append(f'demo: {report["pushes"]} pushes; no diagnostics from planner_node')
    else:
        lines.append(f'demo: {report["pushes"]} pushes; planner {p["state"]} ({p["reason"]}), {p["replans"]} plans, '
                     f'last planning {p["last_planning_seconds"]} s at {p["expansions_per_second"]} expansions/s')
    for name, g in report['task']['goals'].items():
        where = g['final_center'] if g['final_center'] is not None else 'not seen'
        lines.append(f'demo: {name}: center {where}, {"inside" if g["inside"] else "outside"} its region'
                     + (f' ({g["distance_to_region_m"] * 100:.1f} cm away)' if g['distance_to_region_m'] else ''))
    topics = report['topics']
    shown = [t for t in ('/cam0/image_raw', '/cam0/object_labels', LATENTS_TOPIC, RENDER_TOPIC, PLAN_TOPIC, CMD_TOPIC)
             if t in topics]
    if shown:
        lines.append('demo: messages (count, Hz): ' + ', '.join(
            f'{t} {topics[t]["count"]} ({topics[t]["rate_hz"]:.2f})' for t in shown))
    return lines


# ================================================================================================ the monitor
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
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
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
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        sensor = qos_profile_sensor_data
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
            state, reason = values.get('state'), values.get('reason')
            old_state, old_reason = self.planner_values.get('state'), self.planner_values.get('reason')
            # every state change; reason changes too, except the step counter while executing
            if state != old_state or (reason != old_reason and state != 'executing'):
                self.event(f'planner {state}: {reason}')
            plans = _number(values.get('plans_published', '0'))
            if isinstance(plans, int) and plans > self._plans_published:
                planning = _number(values.get('last_planning_s', ''))
                if isinstance(planning, int | float):
                    self.planning_s.append(float(planning))
                self.event(f'plan {plans}: planned for {values.get("last_planning_s")} s at '
                           f'{values.get("expansions_per_second")} expansions/s')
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
        """The model's centers named by the latest latents' label (``objects:a,b,...``); '' when unknown."""
        if self.model_centers is None:
            return []
        names: list[str] = []
        if self.latents_raw is not None:
            from rclpy.serialization import deserialize_message

            with contextlib.suppress(Exception):
                msg = deserialize_message(self.latents_raw, self._Float32MultiArray)
                head, _, tail = msg.layout.dim[0].label.partition(':') if msg.layout.dim else ('', '', '')
                names = tail.split(',') if head == 'objects' and tail else []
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


# ================================================================================================ progress
class Progress:
    """One refreshed status line on a terminal (a plain line every ``period`` s otherwise); events above it."""

    def __init__(self, stream=None, period: float = 15.0):
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.period = period
        self._last_plain = -math.inf
        self._shown = False

    def line(self, t: float, text: str) -> None:
        if self.tty:
            width = max(20, _terminal_width() - 1)
            self.stream.write('\r\x1b[K' + text[:width])
            self._shown = True
        elif t - self._last_plain >= self.period:
            self.stream.write(text + '\n')
            self._last_plain = t
        self.stream.flush()

    def say(self, text: str) -> None:
        if self.tty and self._shown:
            self.stream.write('\r\x1b[K')
            self._shown = False
        self.stream.write(text + '\n')
        self.stream.flush()

    def done(self) -> None:
        if self.tty and self._shown:
            self.stream.write('\n')
            self._shown = False
        self.stream.flush()


def _terminal_width() -> int:
    try:
        return os.get_terminal_size().columns
    except OSError:
        return 120


# ================================================================================================ the demo
@dataclass
class _Signals:
    interrupted: bool = False
    count: int = 0
    hurry: Any = None

    def handler(self, signum, _frame) -> None:
        self.count += 1
        self.interrupted = True
        if self.count > 1 and self.hurry is not None:
            self.hurry.set()


@dataclass
class Demo:
    args: argparse.Namespace
    argv: list[str]
    out: Path = field(init=False)

    def __post_init__(self) -> None:
        self.out = self.args.out
        self.progress = Progress()
        self.t0 = time.monotonic()
        self.task: Task | None = None
        self.launch_cmd: list[str] = []
        self.launcher: subprocess.Popen | None = None
        self.launcher_rc: int | None = None
        self.monitor: Monitor | None = None
        self.calibration: Calibration | None = None
        self.camera: PinholeCamera | None = None
        self.tracker: SuccessTracker | None = None
        self.recorder = FrameRecorder(self.args.fps, self.args.max_frames)
        self.last_frame: np.ndarray | None = None
        self.domain_id: int | None = None
        self.discovery = ''
        self._log_pos = 0
        self._events_shown = 0
        self._state_key: tuple | None = None
        self._state_since = 0.0

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    # ---------------------------------------------------------------- main
    def run(self) -> int:
        import threading

        sig = _Signals(hurry=threading.Event())
        previous = {s: signal.signal(s, sig.handler) for s in (signal.SIGINT, signal.SIGTERM)}
        outcome: Outcome | None = None
        try:
            outcome = self._start()
            if outcome is None:
                outcome = self._loop(sig)
        except Exception as exc:   # still stop the graph and write the report
            outcome = Outcome(False, f'demo error: {type(exc).__name__}: {exc}', EXIT_FAILED)
            raise
        finally:
            self.progress.done()
            if self.launcher is not None:
                self._stop_graph(sig)
            try:
                if outcome is not None:
                    self._finish(outcome)
            finally:
                if self.monitor is not None:
                    self.monitor.close()
                for s, h in previous.items():
                    signal.signal(s, h)
        return outcome.exit_code

    def _start(self) -> Outcome | None:
        a = self.args
        if (self.out / 'report.json').exists():
            print(f'demo: {self.out} already holds a report.json; choose another --out', file=sys.stderr)
            raise SystemExit(EXIT_STARTUP)
        self.out.mkdir(parents=True, exist_ok=True)
        try:
            self.task = load_task(a.task)
        except TaskError as exc:
            return Outcome(False, f'bad task: {exc}', EXIT_STARTUP)
        if self.task.initial is None:
            return Outcome(False, f'task {a.task} has no initial scene for sim_node', EXIT_STARTUP)
        self.tracker = SuccessTracker(self.task)
        from nerfdyn_common.processes import executable, start_in_group

        try:
            launcher = executable('nerfdyn_bringup', 'launch')
        except (FileNotFoundError, LookupError, ValueError) as exc:
            return Outcome(False, f'no launcher: {exc}', EXIT_STARTUP)
        self.domain_id = choose_domain_id(os.environ, a.domain_id)
        self.discovery = a.discovery_range or os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') or 'LOCALHOST'
        ros_home = self.out / 'ros_home'
        ros_home.mkdir(exist_ok=True)
        env = graph_env(os.environ, self.domain_id, self.discovery, ros_home)
        for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_HOME'):
            os.environ[key] = env[key]     # the monitor joins the same graph
        self.launch_cmd = launch_command(launcher, a, self.out / 'logs')
        self.progress.say(f'demo: task {self.task.name or a.task} ({", ".join(self.task.goals)}), camera images '
                          f'{a.image_size}x{a.image_size} at {a.rate:g} Hz, ROS_DOMAIN_ID={self.domain_id}, '
                          f'discovery {self.discovery}, timeout {a.timeout:g} s')
        self.progress.say(f'demo: report folder {self.out}')
        self.progress.say(f'demo: starting the graph: {shlex.join(self.launch_cmd)}')
        with open(self.out / 'launch.log', 'wb') as log:
            self.launcher = start_in_group(self.launch_cmd, env=env, stdin=subprocess.DEVNULL, stdout=log,
                                           stderr=subprocess.STDOUT, cwd=self.out)
        self.monitor = Monitor(self.domain_id, a.camera, self.elapsed)
        return None

    def _loop(self, sig: _Signals) -> Outcome:
        a, m = self.args, self.monitor
        last_progress = -math.inf
        while True:
            m.spin_once(0.05)
            t = self.elapsed()
            if self.launcher_rc is None:
                self.launcher_rc = self.launcher.poll()
            self._relay_launcher_log()
            self._show_events()
            if self.calibration is None:
                problem = self._try_calibration()
                if problem:
                    return Outcome(False, problem, EXIT_STARTUP)
            centers = m.ground_truth()
            if centers is not None:
                self.tracker.update(t, centers)
            state = m.planner_values.get('state')
            reason = m.planner_values.get('reason', '')
            if (state, reason) != self._state_key:
                self._state_key, self._state_since = (state, reason), t
            if self.recorder.due(t):
                frame = self._frame(t)
                if frame is not None:
                    self.recorder.add(t, frame)
                    self.last_frame = frame
            if t - last_progress >= 0.5:
                last_progress = t
                self.progress.line(t, self._status(t))
            outcome = end_decision(
                elapsed=t, timeout=a.timeout, startup_timeout=a.startup_timeout, hold_s=a.hold,
                solved_for=self.tracker.held_for(t), solved_now=self.tracker.solved,
                planner_ready=m.planner_seen_at is not None, planner_state=state, planner_reason=reason,
                planner_state_for=t - self._state_since, launcher_rc=self.launcher_rc, interrupted=sig.interrupted)
            if outcome is not None:
                self.progress.done()
                return outcome

    def _try_calibration(self) -> str | None:
        path = self.out / 'ros_home' / 'nerfdyn' / 'calibration.yaml'
        if not path.exists():
            return None
        try:
            self.calibration = load_calibration(path)
            self.camera = self.calibration.camera(self.args.camera)
        except CalibrationError as exc:
            self.calibration = None
            return f'bad calibration: {exc}'
        except KeyError as exc:
            return f'--camera: {exc.args[0]}'
        self.monitor.event(f'calibration {path}: cameras {", ".join(self.calibration.names)}')
        return None

    def _status(self, t: float) -> str:
        m = self.monitor
        v = m.planner_values
        inside = self.tracker.inside_count if self.tracker else None
        return status_text(t, m.pushes, short_state(v.get('state'), v.get('reason', '')), inside,
                           len(self.task.goals))

    def _frame(self, t: float) -> np.ndarray | None:
        m = self.monitor
        img = m.camera_image()
        if img is None:
            return None
        h = self.args.frame_height
        panel = resize_to_height(img, h)
        if self.camera is not None and (self.camera.width, self.camera.height) == (img.shape[1], img.shape[0]):
            annotate_camera(panel, self.camera, self.task, m.plan, m.centers_with_names())
        v = m.planner_values
        inside = self.tracker.inside_count if self.tracker else None
        caption = status_text(t, m.pushes, short_state(v.get('state'), v.get('reason', ''), 40), inside,
                              len(self.task.goals))
        return compose_frame(panel, m.render_image(), caption, h,
                             camera_title=f'{self.args.camera}: goal regions, planned path, model centers')

    def _relay_launcher_log(self) -> None:
        """Show the launcher's own lines ('[launch] started/died/stopped ...') as events."""
        path = self.out / 'launch.log'
        try:
            with open(path, 'rb') as f:
                f.seek(self._log_pos)
                chunk = f.read()
        except OSError:
            return
        end = chunk.rfind(b'\n')
        if end < 0:
            return
        self._log_pos += end + 1
        for line in chunk[:end].decode(errors='replace').splitlines():
            if line.startswith('[launch]') or 'Traceback' in line or ': error' in line:
                self.monitor.event(line)

    def _show_events(self) -> None:
        events = self.monitor.events
        while self._events_shown < len(events):
            self.progress.say(events[self._events_shown])
            self._events_shown += 1

    # ---------------------------------------------------------------- stopping
    def _stop_graph(self, sig: _Signals) -> None:
        from nerfdyn_common.processes import stop_groups

        if self.launcher.poll() is None:
            self.progress.say(f'demo: stopping the graph (SIGINT to the launcher, pid {self.launcher.pid})')
            sig.hurry.clear()
            outcome = stop_groups([self.launcher], [(signal.SIGINT, 30.0), (signal.SIGTERM, 15.0)], kill_wait=5.0,
                                  kill_leftovers=True, hurry=sig.hurry)[0]
            if outcome.killed:
                self.progress.say('demo: the launcher had to be SIGKILLed')
        self.launcher_rc = self.launcher.poll() if self.launcher_rc is None else self.launcher_rc
        if self.monitor is not None:
            self._relay_launcher_log()
            self._show_events()
        self._kill_leftover_nodes()

    def _kill_leftover_nodes(self) -> None:
        """Last resort when the launcher died without stopping its nodes: SIGKILL their process groups."""
        try:
            text = (self.out / 'launch.log').read_text(errors='replace')
        except OSError:
            return
        for label, pid in started_processes(text).items():
            if _group_leader_alive(pid):
                self.progress.say(f'demo: {label} (pid {pid}) outlived the launcher: SIGKILL')
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(pid, signal.SIGKILL)

    # ---------------------------------------------------------------- report
    def _finish(self, outcome: Outcome) -> None:
        m, a = self.monitor, self.args
        t = self.elapsed()
        files = {'report': 'report.json', 'launch_log': 'launch.log', 'node_logs': 'logs/', 'ros_home': 'ros_home/'}
        if m is not None:
            frame = self._frame(t) if m.image_raw is not None else None
            if frame is None:
                frame = self.last_frame
            if frame is not None:
                save_png(self.out / 'final.png', frame)
                files['final_frame'] = 'final.png'
                n = self.recorder.write_gif(self.out / 'demo.gif', a.gif_frame_ms, frame)
                files['gif'] = f'demo.gif ({n} frames)'
        final = m.ground_truth() if m is not None else None
        tracker = self.tracker
        report = build_report(
            outcome=outcome, task=self.task, task_path=a.task, elapsed=t,
            solved_at=tracker.since if tracker else None,
            first_push_at=m.first_push_at if m else None, planner_ready_at=m.planner_seen_at if m else None,
            pushes=m.pushes if m else 0, planner_values=m.planner_values if m else {},
            planning_s=m.planning_s if m else [],
            topics=m.counter.summary(counted_topics([*SIM_CAMERAS, a.camera])) if m else {},
            diagnostics=m.diag_counter.summary() if m else {},
            final_centers=final or {}, initial_centers=m.initial_ground_truth() if m else {},
            command=self.argv, launch_cmd=self.launch_cmd, launcher_rc=self.launcher_rc,
            options={'task': str(a.task), 'timeout': a.timeout, 'startup_timeout': a.startup_timeout,
                     'image_size': a.image_size, 'rate_hz': a.rate, 'camera': a.camera, 'fps': a.fps,
                     'hold_s': a.hold, 'domain_id': self.domain_id, 'discovery_range': self.discovery,
                     'launch_args': list(a.launch_args)},
            files=files, machine=machine_info())
        path = self.out / 'report.json'
        path.write_text(json.dumps(report, indent=2) + '\n')
        for line in summary_lines(report):
            print(line)
        print(f'demo: report {path}')


def _group_leader_alive(pid: int) -> bool:
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return False
    return fields[0] not in 'ZX' and int(fields[2]) == pid


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    return Demo(args, ['demo', *argv]).run()


if __name__ == '__main__':
    sys.exit(main())
