"""``hsv_tool``: HSV statistics of an image region or of each object-table mask, for tuning the table.

Examples::

    hsv_tool frame.png --roi 300,200,40,30          # statistics of a 40x30 region at (300, 200)
    hsv_tool frame.png                              # statistics of every current mask of the table
    hsv_tool --bag runs/rec0 --topic /cam0/image_raw --index 10 --table my_table.yaml
    hsv_tool frame.png --save-labels labels.png     # also write a false-color label image

Units are OpenCV's 8-bit HSV, as in the object table: H 0..179 (= degrees / 2), S and V 0..255.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_perception.image_codec import ColorImage, ImageRejected, decode_color
from nerfdyn_perception.masks import (
    HUE_MAX,
    MaskConfig,
    ObjectTable,
    TableError,
    circular_hue_stats,
    classify_hsv,
    labels_reference,
    load_object_table,
    to_hsv,
)

PERCENTILES = (1, 5, 50, 95, 99)
MARGIN_H = 2        # hue units added around the observed spread in the suggested range
MARGIN_SV = 20      # below the observed 1st percentile of S and V


class ToolError(RuntimeError):
    pass


# ---------------------------------------------------------------------- input
def read_image_file(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file (alpha dropped)."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ToolError(f'{path}: cannot read as an image')
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_bag_image(bag: Path, topic: str, index: int) -> tuple[np.ndarray, str]:
    """(H, W, 3) RGB of message ``index`` (negative: from the end) of an Image/CompressedImage topic."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    try:
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    except Exception as exc:   # rosbags raises several unrelated types for unreadable bags
        raise ToolError(f'{bag}: cannot open bag: {exc}') from exc
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            topics = sorted({c.topic for c in reader.connections})
            raise ToolError(f'{bag}: no topic {topic!r} (topics: {", ".join(topics)})')
        count = sum(c.msgcount for c in conns)
        i = index + count if index < 0 else index
        if not 0 <= i < count:
            raise ToolError(f'{bag}: {topic} has {count} messages, index {index} is out of range')
        for k, (conn, _t, raw) in enumerate(reader.messages(connections=conns)):
            if k == i:
                msg = reader.deserialize(raw, conn.msgtype)
                return _rgb_from_msg(msg, conn.msgtype), f'{bag} {topic} [{i}/{count}]'
        raise ToolError(f'{bag}: {topic}: message {i} not found')
    finally:
        reader.close()


def _rgb_from_msg(msg, msgtype: str) -> np.ndarray:
    if msgtype.endswith('CompressedImage'):
        bgr = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ToolError(f'cannot decode a {msg.format!r} CompressedImage')
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    try:
        img: ColorImage = decode_color(msg)
    except ImageRejected as exc:
        raise ToolError(str(exc)) from exc
    return img.rgb()


def parse_roi(text: str, width: int, height: int) -> tuple[int, int, int, int]:
    try:
        x, y, w, h = (int(v) for v in text.split(','))
    except ValueError:
        raise ToolError(f'--roi: expected x,y,w,h (four integers), got {text!r}') from None
    if w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > width or y + h > height:
        raise ToolError(f'--roi {text}: outside the {width}x{height} image')
    return x, y, w, h


# ---------------------------------------------------------------------- statistics
def hsv_stats(hsv_pixels: np.ndarray) -> dict:
    """Statistics of (N, 3) uint8 HSV pixels (hue statistics on the circle)."""
    n = int(hsv_pixels.shape[0])
    out: dict = {'pixels': n}
    if n == 0:
        return out
    h = hsv_pixels[:, 0].astype(np.float64)
    mean, std = circular_hue_stats(h)
    # Percentiles of hue relative to the circular mean, so that red (wrapping at 0) reads naturally.
    rel = (h - mean + 90.0) % 180.0 - 90.0
    out['h'] = {'mean': round(mean, 2), 'mean_deg': round(2 * mean, 1), 'std': round(std, 2),
                **{f'p{p}': round(float((mean + v) % 180.0), 1) for p, v in zip(
                    PERCENTILES, np.percentile(rel, PERCENTILES), strict=True)}}
    for name, col in (('s', 1), ('v', 2)):
        vals = hsv_pixels[:, col].astype(np.float64)
        out[name] = {'mean': round(float(vals.mean()), 2), 'std': round(float(vals.std()), 2),
                     'min': int(vals.min()), 'max': int(vals.max()),
                     **{f'p{p}': round(float(v), 1) for p, v in zip(
                         PERCENTILES, np.percentile(vals, PERCENTILES), strict=True)}}
    lo_rel, hi_rel = np.percentile(rel, [1, 99])
    lo = int(np.floor(mean + lo_rel)) - MARGIN_H
    hi = int(np.ceil(mean + hi_rel)) + MARGIN_H
    out['suggested'] = {'h': [lo % (HUE_MAX + 1), hi % (HUE_MAX + 1)],
                        's': [max(0, int(out['s']['p1']) - MARGIN_SV), 255],
                        'v': [max(0, int(out['v']['p1']) - MARGIN_SV), 255]}
    return out


def analyse(rgb: np.ndarray, table: ObjectTable, config: MaskConfig, roi: tuple[int, int, int, int] | None) -> dict:
    hsv = to_hsv(rgb)
    h, w = rgb.shape[:2]
    report: dict = {'width': w, 'height': h}
    if roi is not None:
        x, y, rw, rh = roi
        report['roi'] = {'x': x, 'y': y, 'w': rw, 'h': rh, **hsv_stats(hsv[y:y + rh, x:x + rw].reshape(-1, 3))}
        return report
    labels = labels_reference(rgb, table, config)   # one image: cheaper than building Masker's table
    report['labels'] = labels
    entries = []
    for k, e in enumerate(table.entries, start=1):
        stats = hsv_stats(hsv[labels == k])
        entries.append({'label': k, 'name': e.name, 'role': e.role,
                        'ranges': [r.to_dict() for r in e.ranges], **stats})
    report['entries'] = entries
    # Saturated pixels no entry claims: usually an object the table misses, or a hue band too narrow.
    s_min = min(r.s[0] for e in table.entries for r in e.ranges)
    unclaimed = (classify_hsv(hsv, table) == 0) & (hsv[..., 1] >= s_min)   # before the median filter
    report['unclaimed_saturated'] = {'s_min': s_min, **hsv_stats(hsv[unclaimed])}
    report['overlaps'] = [list(p) for p in table.overlaps()]
    return report


# ---------------------------------------------------------------------- output
def _fmt_channel(name: str, d: dict) -> str:
    ps = ' '.join(f'p{p} {d[f"p{p}"]:g}' for p in PERCENTILES)
    if name == 'H':
        return f'    H  mean {d["mean"]:6.2f} ({d["mean_deg"]:.1f} deg)  std {d["std"]:5.2f} | {ps}'
    return f'    {name}  mean {d["mean"]:6.2f}  std {d["std"]:5.2f} | {ps} | min {d["min"]} max {d["max"]}'


def _fmt_stats(d: dict) -> list[str]:
    if d['pixels'] == 0:
        return []
    s = d['suggested']
    return [_fmt_channel('H', d['h']), _fmt_channel('S', d['s']), _fmt_channel('V', d['v']),
            f'    suggested range: {{h: {s["h"]}, s: {s["s"]}, v: {s["v"]}}}']


def format_report(report: dict, source: str, table: ObjectTable) -> str:
    n = report['width'] * report['height']
    lines = [f'image: {source} ({report["width"]}x{report["height"]}); HSV in OpenCV units '
             f'(H 0..179 = degrees / 2, S and V 0..255)']
    if 'roi' in report:
        r = report['roi']
        lines.append(f'region x={r["x"]} y={r["y"]} w={r["w"]} h={r["h"]}: {r["pixels"]} px')
        lines += _fmt_stats(r)
        return '\n'.join(lines)
    lines.append(f'object table: {table.source} ({len(table.entries)} entries)')
    for e in report['entries']:
        ranges = ', '.join(f'{{h: {r["h"]}, s: {r["s"]}, v: {r["v"]}}}' for r in e['ranges'])
        lines.append(f'label {e["label"]:3d} {e["name"]} ({e["role"]}): {e["pixels"]} px '
                     f'({100.0 * e["pixels"] / n:.2f} %); table range {ranges}')
        lines += _fmt_stats(e)
    u = report['unclaimed_saturated']
    lines.append(f'unclaimed pixels with S >= {u["s_min"]}: {u["pixels"]} px')
    lines += _fmt_stats(u)
    for a, b in report['overlaps']:
        lines.append(f'note: the ranges of {a!r} and {b!r} overlap; {a!r} (earlier in the table) wins those pixels')
    return '\n'.join(lines)


def false_color(labels: np.ndarray, table: ObjectTable) -> np.ndarray:
    """(H, W, 3) uint8 BGR visualization: each label in its table rgb (or a gray level), background black."""
    colors = np.zeros((256, 3), np.uint8)
    for k, e in enumerate(table.entries, start=1):
        rgb = e.rgb if e.rgb is not None else (k / len(table.entries),) * 3
        colors[k] = np.round(np.asarray(rgb[::-1]) * 255).astype(np.uint8)
    return colors[labels]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='hsv_tool', description=__doc__.split('\n\n')[0],
        epilog='HSV units are OpenCV 8-bit (H 0..179 = degrees / 2, S, V 0..255), as in the object table. '
               'The suggested range spans the 1st..99th percentile of H (plus 2 units) and S, V from their '
               '1st percentile minus 20 up to 255.',
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('image', nargs='?', type=Path, help='image file (png, jpg, ...); or use --bag and --topic')
    p.add_argument('--bag', type=Path, help='rosbag2 directory (read with rosbags)')
    p.add_argument('--topic', help='image topic in the bag (sensor_msgs/Image or CompressedImage)')
    p.add_argument('--index', type=int, default=0, help='message index on the topic (negative: from the end)')
    p.add_argument('--roi', help='x,y,w,h: statistics of this region instead of the table masks')
    p.add_argument('--table', type=Path, help='object table YAML (default: the packaged sim palette table)')
    p.add_argument('--morphology-kernel', type=int, default=0,
                   help='median filter side as mask_node (default 0 = auto: 3 from 240 px on the short side, else off)')
    p.add_argument('--save-labels', type=Path, help='write a false-color label image here (PNG)')
    p.add_argument('--json', action='store_true', help='print the statistics as JSON')
    return p


@stops_cleanly('hsv_tool')
def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if (args.image is None) == (args.bag is None):
        parser.error('give either an image file or --bag with --topic')
    if args.bag is not None and not args.topic:
        parser.error('--bag needs --topic')
    try:
        table = load_object_table(args.table)
        config = MaskConfig(median_kernel=args.morphology_kernel)
        if args.bag is not None:
            rgb, source = read_bag_image(args.bag, args.topic, args.index)
        else:
            rgb, source = read_image_file(args.image), str(args.image)
        roi = parse_roi(args.roi, rgb.shape[1], rgb.shape[0]) if args.roi else None
        report = analyse(rgb, table, config, roi)
    except (ToolError, TableError, ValueError) as exc:
        print(f'hsv_tool: {exc}', file=sys.stderr)
        return 1
    labels = report.pop('labels', None)
    if args.save_labels is not None:
        if labels is None:
            labels = labels_reference(rgb, table, config)
        cv2.imwrite(str(args.save_labels), false_color(labels, table))
    if args.json:
        print(json.dumps({'source': source, **report}, indent=2))
    else:
        print(format_report(report, source, table))
    return 0


if __name__ == '__main__':
    sys.exit(main())
