"""Object colors: well-separated saturated hues, so masks can come from plain color thresholds.

The pusher is red (as in the paper). The objects draw their colors from the other hues; every
scene samples from the whole palette, so a model trained on 4-object scenes has seen every color
that an 8-object scene uses. Hues are 36 degrees apart (18 OpenCV hue units), which leaves a
+-7 unit threshold band per color with margin on both sides.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

PUSHER_HUE_DEG = 0.0
OBJECT_HUES_DEG = (36.0, 72.0, 108.0, 144.0, 180.0, 216.0, 252.0, 288.0, 324.0)
OBJECT_COLOR_NAMES = (
    'orange', 'yellow', 'lime', 'green', 'cyan', 'azure', 'blue', 'violet', 'magenta',
)
SATURATION = 0.9
VALUE = 0.9


@dataclass(frozen=True)
class PaletteColor:
    """One palette entry: a name, its hue in degrees and its RGB in [0, 1]."""

    name: str
    hue_deg: float
    rgb: tuple[float, float, float]

    @property
    def rgba(self) -> tuple[float, float, float, float]:
        return (*self.rgb, 1.0)

    @property
    def opencv_hue(self) -> int:
        """The hue on OpenCV's 0..179 scale (uint8 HSV images)."""
        return round(self.hue_deg / 2.0) % 180


def _color(name: str, hue_deg: float) -> PaletteColor:
    rgb = colorsys.hsv_to_rgb(hue_deg / 360.0, SATURATION, VALUE)
    return PaletteColor(name, hue_deg, tuple(round(c, 4) for c in rgb))


PUSHER_COLOR = _color('red', PUSHER_HUE_DEG)
OBJECT_COLORS: tuple[PaletteColor, ...] = tuple(
    _color(n, h) for n, h in zip(OBJECT_COLOR_NAMES, OBJECT_HUES_DEG, strict=True)
)
MAX_OBJECTS = len(OBJECT_COLORS)


def object_color(name: str) -> PaletteColor:
    """Look up an object color by name (raises KeyError naming the known colors)."""
    for c in OBJECT_COLORS:
        if c.name == name:
            return c
    raise KeyError(f'unknown object color {name!r}; palette: {", ".join(OBJECT_COLOR_NAMES)}')
