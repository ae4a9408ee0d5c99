"""The ``/nerfdyn/latents`` message layout, defined and parsed here only.

``std_msgs/Float32MultiArray`` with the (m, k) latents row-major: ``layout.dim[0]`` = (label
``'objects:<name_0>,...,<name_m-1>'``, size m, stride m * k), ``layout.dim[1]`` = (label ``'latent'``, size k,
stride k), data_offset 0. The object names (object-table names) ride in the first dimension's label so that
one message is self-contained. The message has no header: the matching stamp is that of the
``/nerfdyn/object_centers`` message published right before it.

Pure module (numpy); the message helpers import std_msgs only when called.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

OBJECTS_LABEL = 'objects'
LATENT_LABEL = 'latent'


@dataclass(frozen=True)
class ArrayLayout:
    """A ``std_msgs/Float32MultiArray`` without the message type: dims (label, size, stride), flat data."""

    dims: tuple[tuple[str, int, int], ...]
    data: np.ndarray          # (m * k,) float32, row-major
    data_offset: int = 0


def objects_label(names: Sequence[str]) -> str:
    """``'objects:red,orange,...'``: the first dimension's label, carrying the object names in order."""
    bad = [n for n in names if not n or ',' in n or ':' in n]
    if bad:
        raise ValueError(f'object names must be non-empty and free of "," and ":", got {bad}')
    return f'{OBJECTS_LABEL}:{",".join(names)}'


def latents_layout(latents: np.ndarray, names: Sequence[str]) -> ArrayLayout:
    """The layout for (m, k) ``latents`` of the objects ``names`` (m,); object j's latent is
    ``data[j * k:(j + 1) * k]`` (the ROS MultiArrayLayout convention, data_offset 0)."""
    z = np.asarray(latents, dtype=np.float32)
    if z.ndim != 2 or z.shape[0] != len(names):
        raise ValueError(f'latents {z.shape} for {len(names)} object names: expected (m, k) with m = names')
    m, k = z.shape
    return ArrayLayout(((objects_label(names), m, m * k), (LATENT_LABEL, k, k)), np.ascontiguousarray(z).reshape(-1))


def parse_latents(dims: Sequence[tuple[str, int, int]], data: Sequence[float],
                  data_offset: int = 0) -> tuple[tuple[str, ...], np.ndarray]:
    """Inverse of :func:`latents_layout`: (names (m,), latents (m, k) float32).

    ``dims``: (label, size, stride) per dimension (``[(d.label, d.size, d.stride) for d in msg.layout.dim]``).
    """
    if len(dims) != 2:
        raise ValueError(f'expected 2 dimensions (objects, latent), got {len(dims)}')
    (label0, m, _), (label1, k, _) = dims
    head, _, tail = label0.partition(':')
    if head != OBJECTS_LABEL or label1 != LATENT_LABEL:
        raise ValueError(f'dimension labels {label0!r}, {label1!r}: expected "objects:<names>" and "latent"')
    names = tuple(tail.split(',')) if tail else ()
    if len(names) != m:
        raise ValueError(f'{len(names)} object names for {m} objects')
    arr = np.asarray(data, dtype=np.float32)[data_offset:]
    if arr.size < m * k:
        raise ValueError(f'{arr.size} numbers for {m} x {k} latents')
    return names, arr[: m * k].reshape(m, k)


def latents_message(latents: np.ndarray, names: Sequence[str]) -> Any:
    """The ``std_msgs/Float32MultiArray`` (rclpy) of the latents."""
    from std_msgs.msg import Float32MultiArray, MultiArrayDimension, MultiArrayLayout

    layout = latents_layout(latents, names)
    dims = [MultiArrayDimension(label=label, size=size, stride=stride) for label, size, stride in layout.dims]
    return Float32MultiArray(layout=MultiArrayLayout(dim=dims, data_offset=layout.data_offset), data=layout.data)


def parse_latents_message(msg: Any) -> tuple[tuple[str, ...], np.ndarray]:
    """(names, (m, k) latents) of a ``Float32MultiArray`` (rclpy or rosbags); ``ValueError`` if malformed."""
    dims = [(d.label, d.size, d.stride) for d in msg.layout.dim]
    return parse_latents(dims, msg.data, data_offset=msg.layout.data_offset)
