"""sensor_msgs/Image <-> numpy, without cv_bridge (none in the pip ROS wheels).

Pure module: works on any object with the Image fields (rclpy messages, rosbags messages, or a
plain namespace), so nodes, tools and tests share one decoder. ``parse_image_cdr`` and
``label_image_cdr`` read and write the serialized (CDR) form directly: mask_node subscribes with
``raw=True`` and publishes bytes, which skips rclpy's conversion of a 900 KiB message into Python
objects and back (about 1 ms per 640x480 image here).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

# encoding -> (channels, color byte order)
COLOR_ENCODINGS: dict[str, tuple[int, str]] = {
    'rgb8': (3, 'rgb'), 'bgr8': (3, 'bgr'), 'rgba8': (4, 'rgb'), 'bgra8': (4, 'bgr'),
}
LABEL_ENCODING = 'mono8'

# Rejection reasons (counter keys in mask_node's diagnostics).
BAD_ENCODING = 'encoding'
BAD_SIZE = 'size'
BAD_DATA = 'data'
REASONS = (BAD_ENCODING, BAD_SIZE, BAD_DATA)


class ImageRejected(ValueError):
    """An Image message that cannot be used; ``reason`` is one of ``REASONS``."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class ColorImage:
    """A decoded color image: ``pixels`` (H, W, C) uint8 view of the message buffer, C = 3 or 4."""

    pixels: np.ndarray
    order: str          # 'rgb' or 'bgr'
    encoding: str

    def rgb(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB copy."""
        px = self.pixels[..., :3]
        return np.ascontiguousarray(px[..., ::-1] if self.order == 'bgr' else px)


def _buffer(data: Any) -> np.ndarray:
    if isinstance(data, np.ndarray):
        return data.reshape(-1).view(np.uint8)
    return np.frombuffer(data, dtype=np.uint8)   # array.array('B') / bytes / memoryview: zero-copy


def decode_color(msg: Any, expected_size: tuple[int, int] | None = None) -> ColorImage:
    """Decode an rgb8 / bgr8 / rgba8 / bgra8 Image (zero-copy when rows are unpadded).

    Args:
        msg: object with height, width, encoding, step, data (is_bigendian is irrelevant for 8-bit).
        expected_size: (width, height) the camera should deliver; a different size is rejected.
    Raises:
        ImageRejected: unsupported encoding, wrong size, or inconsistent step / data length.
    """
    enc = str(msg.encoding)
    if enc not in COLOR_ENCODINGS:
        raise ImageRejected(BAD_ENCODING, f'unsupported encoding {enc!r} (accepted: {", ".join(COLOR_ENCODINGS)})')
    c, order = COLOR_ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if expected_size is not None and (w, h) != tuple(expected_size):
        raise ImageRejected(BAD_SIZE, f'image {w}x{h} but camera_info/calibration says '
                                      f'{expected_size[0]}x{expected_size[1]}')
    if h <= 0 or w <= 0:
        raise ImageRejected(BAD_DATA, f'empty image {w}x{h}')
    buf = _buffer(msg.data)
    if step < w * c or buf.size < step * h:
        raise ImageRejected(BAD_DATA, f'{buf.size} bytes with step {step} for a {w}x{h} {enc} image '
                                      f'(need step >= {w * c} and {step * h} bytes)')
    px = buf[: step * h].reshape(h, step)
    px = px[:, : w * c].reshape(h, w, c) if step != w * c else px.reshape(h, w, c)
    return ColorImage(px, order, enc)


def decode_labels(msg: Any) -> np.ndarray:
    """(H, W) uint8 view of a mono8 label Image."""
    if msg.encoding != LABEL_ENCODING:
        raise ImageRejected(BAD_ENCODING, f'label image encoding {msg.encoding!r}, expected {LABEL_ENCODING!r}')
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = _buffer(msg.data)
    if step < w or buf.size < step * h:
        raise ImageRejected(BAD_DATA, f'{buf.size} bytes with step {step} for a {w}x{h} mono8 image')
    return buf[: step * h].reshape(h, step)[:, :w]


def label_fields(labels: np.ndarray) -> dict[str, Any]:
    """Image fields (height, width, encoding, is_bigendian, step, data) of (H, W) uint8 labels."""
    if labels.ndim != 2 or labels.dtype != np.uint8:
        raise ValueError(f'labels: expected (H, W) uint8, got {labels.shape} {labels.dtype}')
    h, w = labels.shape
    return {'height': h, 'width': w, 'encoding': LABEL_ENCODING, 'is_bigendian': 0, 'step': w,
            'data': np.ascontiguousarray(labels).tobytes()}


def color_fields(pixels: np.ndarray, encoding: str = 'rgb8') -> dict[str, Any]:
    """Image fields of (H, W, C) uint8 pixels already in ``encoding``'s channel order."""
    c = COLOR_ENCODINGS[encoding][0]
    if pixels.ndim != 3 or pixels.shape[2] != c or pixels.dtype != np.uint8:
        raise ValueError(f'{encoding}: expected (H, W, {c}) uint8, got {pixels.shape} {pixels.dtype}')
    h, w, _ = pixels.shape
    return {'height': h, 'width': w, 'encoding': encoding, 'is_bigendian': 0, 'step': w * c,
            'data': np.ascontiguousarray(pixels).tobytes()}


def encode_rgb(rgb: np.ndarray, encoding: str) -> np.ndarray:
    """(H, W, 3) RGB -> (H, W, C) pixels in ``encoding`` (alpha 255), for publishers and tests."""
    c, order = COLOR_ENCODINGS[encoding]
    px = rgb[..., ::-1] if order == 'bgr' else rgb
    if c == 4:
        px = np.concatenate([px, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=-1)
    return np.ascontiguousarray(px, dtype=np.uint8)


def stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


# ---------------------------------------------------------------------- CDR (XCDR1, as rmw_fastrtps writes it)
_CDR_BE, _CDR_LE = b'\x00\x00', b'\x00\x01'


@dataclass(frozen=True)
class RawImage:
    """A sensor_msgs/Image parsed from CDR bytes; ``data`` is a zero-copy view into them.

    ``header_cdr`` is the serialized prefix up to the end of the header (encapsulation + stamp +
    frame_id), reused verbatim for the label message so that its header is byte-identical.
    """

    stamp_sec: int
    stamp_nanosec: int
    frame_id: str
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: memoryview
    header_cdr: memoryview
    little_endian: bool

    @property
    def stamp_ns(self) -> int:
        return self.stamp_sec * 1_000_000_000 + self.stamp_nanosec


class _Reader:
    def __init__(self, buf: memoryview, little: bool):
        self.buf, self.pos, self.e = buf, 4, '<' if little else '>'   # alignment counts from after the 4-byte header

    def align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def u32(self) -> int:
        self.align(4)
        (v,) = struct.unpack_from(self.e + 'I', self.buf, self.pos)
        self.pos += 4
        return v

    def i32(self) -> int:
        self.align(4)
        (v,) = struct.unpack_from(self.e + 'i', self.buf, self.pos)
        self.pos += 4
        return v

    def u8(self) -> int:
        v = self.buf[self.pos]
        self.pos += 1
        return v

    def string(self) -> str:
        n = self.u32()
        if n == 0 or self.pos + n > len(self.buf):
            raise ValueError(f'bad CDR string length {n} at offset {self.pos}')
        raw = bytes(self.buf[self.pos:self.pos + n - 1])    # n counts the terminating NUL
        self.pos += n
        return raw.decode('utf-8', errors='replace')

    def octets(self) -> memoryview:
        n = self.u32()
        if self.pos + n > len(self.buf):
            raise ValueError(f'CDR sequence of {n} bytes runs past the end ({len(self.buf)} bytes)')
        v = self.buf[self.pos:self.pos + n]
        self.pos += n
        return v


def parse_image_cdr(data: bytes | bytearray | memoryview) -> RawImage:
    """Parse a serialized sensor_msgs/Image (rclpy ``raw=True`` subscriptions deliver these bytes).

    Raises:
        ImageRejected (reason 'data'): truncated or not plain CDR.
    """
    buf = memoryview(data).cast('B')
    if len(buf) < 4 or bytes(buf[:2]) not in (_CDR_BE, _CDR_LE):
        raise ImageRejected(BAD_DATA, f'not a CDR-encoded message (header {bytes(buf[:4]).hex()})')
    little = bytes(buf[:2]) == _CDR_LE
    r = _Reader(buf, little)
    try:
        sec, nanosec = r.i32(), r.u32()
        frame_id = r.string()
        header_end = r.pos
        height, width = r.u32(), r.u32()
        encoding = r.string()
        is_bigendian = r.u8()
        step = r.u32()
        payload = r.octets()
    except (struct.error, ValueError, IndexError) as exc:
        raise ImageRejected(BAD_DATA, f'malformed Image message ({len(buf)} bytes): {exc}') from exc
    return RawImage(sec, nanosec, frame_id, height, width, encoding, is_bigendian, step, payload,
                    buf[:header_end], little)


def label_image_cdr(source: RawImage, labels: np.ndarray) -> bytes:
    """Serialized mono8 Image of (H, W) uint8 ``labels`` with ``source``'s header (same bytes)."""
    if labels.ndim != 2 or labels.dtype != np.uint8:
        raise ValueError(f'labels: expected (H, W) uint8, got {labels.shape} {labels.dtype}')
    h, w = labels.shape
    e = '<' if source.little_endian else '>'
    head = bytes(source.header_cdr)
    pad = b'\x00' * ((-(len(head) - 4)) % 4)
    enc = LABEL_ENCODING.encode() + b'\x00'
    body = struct.pack(e + 'III', h, w, len(enc)) + enc + b'\x00'          # ..., encoding, is_bigendian = 0
    pos = len(head) + len(pad) + len(body)
    pad2 = b'\x00' * ((-(pos - 4)) % 4)
    return b''.join((head, pad, body, pad2, struct.pack(e + 'II', w, h * w), np.ascontiguousarray(labels).data))
