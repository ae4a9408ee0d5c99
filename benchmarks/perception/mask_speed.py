#!/usr/bin/env python3
"""Labelling speed on one core: a set of four 640x480 sim frames -> four label images (issue 3, item 7).

Target: < 5 ms per set of four frames with ``cv2.setNumThreads(1)`` (the process is also pinned to
one CPU). Times the default pipeline (lookup-table thresholds + the 'auto' 3x3 median at this size),
the thresholds alone, each accepted encoding, the cvtColor reference, and 64x64 sets.

    python benchmarks/perception/mask_speed.py                  # writes results/mask_speed.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_perception.image_codec import encode_rgb
from nerfdyn_perception.masks import MaskConfig, Masker, labels_reference, load_object_table
from nerfdyn_sim.cameras import RigConfig
from nerfdyn_sim.cell import CellConfig, PushingCell

DEFAULT_OUT = Path(__file__).resolve().parent / 'results' / 'mask_speed.json'


def sim_frames(width: int, height: int, num_objects: int, seed: int) -> np.ndarray:
    """(4, H, W, 3) uint8 RGB of a pushed sim scene."""
    with PushingCell(CellConfig(), RigConfig(width=width, height=height)) as cell:
        cell.reset(seed, num_objects)
        start = cell.pusher_target
        toward = -np.sign(start[:2]) * 0.02 / np.sqrt(2)
        for _ in range(3):
            cmd = cell.pusher_target.copy()
            cmd[:2] += toward
            cell.command_pusher(cmd)
        return cell.render()


def time_ms(fn, repeats: int, warmup: int = 5) -> dict:
    for _ in range(warmup):
        fn()
    t = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        t[i] = time.perf_counter() - t0
    t *= 1e3
    return {'median_ms': round(float(np.median(t)), 4), 'mean_ms': round(float(t.mean()), 4),
            'p90_ms': round(float(np.percentile(t, 90)), 4), 'min_ms': round(float(t.min()), 4),
            'repeats': repeats}


@stops_cleanly('mask_speed')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--repeats', type=int, default=300)
    p.add_argument('--objects', type=int, default=8)
    p.add_argument('--seed', type=int, default=1)
    p.add_argument('--no-pin', action='store_true', help='do not pin the process to one CPU')
    p.add_argument('--note', default='', help='free text stored in the JSON (e.g. what else ran on the machine)')
    p.add_argument('--out', type=Path, default=DEFAULT_OUT)
    a = p.parse_args(argv)
    cv2.setNumThreads(1)
    pinned = None
    if not a.no_pin and hasattr(os, 'sched_setaffinity'):
        cpu = sorted(os.sched_getaffinity(0))[-1]
        os.sched_setaffinity(0, {cpu})
        pinned = cpu
    table = load_object_table()
    t0 = time.perf_counter()
    masker = Masker(table)                                   # default config: median 'auto'
    build_s = time.perf_counter() - t0
    raw_masker = Masker(table, MaskConfig(median_kernel=1))

    results: dict = {}
    for w, h in ((640, 480), (64, 64)):
        frames = sim_frames(w, h, a.objects, a.seed)
        key = f'{w}x{h}x4'
        r = {'median_kernel_in_use': MaskConfig().kernel_for(h, w),
             'default_pipeline': time_ms(lambda f=frames: masker.labels(f), a.repeats),
             'thresholds_only': time_ms(lambda f=frames: raw_masker.labels(f), a.repeats)}
        for enc in ('rgb8', 'bgr8', 'rgba8', 'bgra8'):
            px = np.stack([encode_rgb(im, enc) for im in frames])
            order = 'bgr' if enc.startswith('bgr') else 'rgb'
            masker.labels(px, order)    # build the BGR table outside the timing
            # mask_node labels each camera's message on its own: four calls per set
            r[f'per_image_calls_{enc}'] = time_ms(lambda px=px, o=order: [masker.labels(im, o) for im in px],
                                                  a.repeats)
        r['cvtcolor_reference'] = time_ms(lambda f=frames: labels_reference(f, table), max(20, a.repeats // 10))
        assert np.array_equal(masker.labels(frames), labels_reference(frames, table))
        results[key] = r
        print(f'{key}: default {r["default_pipeline"]["median_ms"]:.3f} ms (median of {a.repeats}), thresholds '
              f'only {r["thresholds_only"]["median_ms"]:.3f} ms, 4 single-image rgb8 calls '
              f'{r["per_image_calls_rgb8"]["median_ms"]:.3f} ms, cvtColor reference '
              f'{r["cvtcolor_reference"]["median_ms"]:.3f} ms', flush=True)
    doc = {
        'benchmark': 'mask_speed',
        'command': ' '.join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
        'target': 'labels for four 640x480 frames < 5 ms on one core',
        'config': {'repeats': a.repeats, 'objects': a.objects, 'seed': a.seed, 'object_table': table.source,
                   'entries': len(table.entries)},
        'machine': {'cpu_count': os.cpu_count(), 'pinned_cpu': pinned, 'opencv_threads': cv2.getNumThreads(),
                    'platform': platform.platform(), 'processor': platform.processor(),
                    'python': platform.python_version(), 'opencv': cv2.__version__, 'numpy': np.__version__,
                    'load_avg_1min': round(os.getloadavg()[0], 2), 'note': a.note},
        'lookup_table_build_s': round(build_s, 3),
        'results': results,
        'meets_target': results['640x480x4']['default_pipeline']['median_ms'] < 5.0,
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(doc, indent=2) + '\n')
    print(f'wrote {a.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
