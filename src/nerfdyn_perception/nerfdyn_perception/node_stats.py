"""Counters behind mask_node's /diagnostics (pure, testable; levels and rate limiting: nerfdyn_common.status)."""

from __future__ import annotations

from dataclasses import dataclass, field

from nerfdyn_common.status import ERROR, OK, WARN
from nerfdyn_perception.image_codec import REASONS


@dataclass
class CameraStats:
    """Per-camera counters: totals since start plus a window reset at each diagnostics report."""

    received: int = 0
    published: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REASONS, 0))
    last_stamp_ns: int | None = None
    camera_info: str = 'not received'     # 'ok', 'not received', or what disagrees
    camera_info_ok: bool | None = None
    # window
    w_published: int = 0
    w_rejected: int = 0
    w_ms_sum: float = 0.0
    w_ms_max: float = 0.0

    def record_published(self, stamp_ns: int, ms: float) -> None:
        self.received += 1
        self.published += 1
        self.last_stamp_ns = stamp_ns
        self.w_published += 1
        self.w_ms_sum += ms
        self.w_ms_max = max(self.w_ms_max, ms)

    def record_rejected(self, reason: str) -> None:
        self.received += 1
        self.rejected[reason] += 1
        self.w_rejected += 1

    def report(self, period_s: float) -> tuple[int, str, dict[str, str]]:
        """(level, message, key/values) for the window since the last report; resets the window."""
        rate = self.w_published / period_s if period_s > 0 else 0.0
        mean_ms = self.w_ms_sum / self.w_published if self.w_published else 0.0
        values = {
            'received': str(self.received), 'published': str(self.published),
            **{f'rejected_{r}': str(n) for r, n in self.rejected.items()},
            'rate_hz': f'{rate:.2f}', 'mean_ms': f'{mean_ms:.3f}', 'max_ms': f'{self.w_ms_max:.3f}',
            'last_stamp_ns': str(self.last_stamp_ns if self.last_stamp_ns is not None else ''),
            'camera_info': self.camera_info,
        }
        if self.camera_info_ok is False:
            level, message = ERROR, f'camera_info disagrees with the calibration: {self.camera_info}'
        elif self.w_rejected:
            level, message = WARN, f'{self.w_rejected} images rejected in the last {period_s:.1f} s'
        elif self.w_published == 0:
            level, message = WARN, 'no images' if self.received == 0 else f'no images for {period_s:.1f} s'
        else:
            level, message = OK, f'labelling at {rate:.1f} Hz, {mean_ms:.2f} ms per image'
        self.w_published = self.w_rejected = 0
        self.w_ms_sum = self.w_ms_max = 0.0
        return level, message, values
