"""The demo's pictures: goal regions and the planned path projected into a camera image, captions, the
frame next to the model's rendering, and the GIF / PNG writers."""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from nerfdyn_common.calibration import PinholeCamera
from nerfdyn_common.topics import RENDER_TOPIC
from nerfdyn_planner.tasks import GoalRegion, Task

CAPTION_HEIGHT = 28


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
