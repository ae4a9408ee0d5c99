"""``bag_info BAG [BAG ...]``: per-topic message counts, duration, frames and damage of cell bags."""

from __future__ import annotations

import argparse
import json
import sys

from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_common.dataset import load_episode


def summarize(bag: str) -> dict:
    ep = load_episode(bag, strict=False)
    stamps = [f.stamp_ns for f in ep.frames]
    return {
        'bag': str(ep.path),
        'source': ep.sidecar.get('source', 'unknown'),
        'cameras': [c.name for c in ep.cameras],
        'topics': ep.topic_counts,
        'frames': len(ep.frames),
        'incomplete_frames': ep.incomplete_frames,
        'duration_s': (stamps[-1] - stamps[0]) / 1e9 if len(stamps) > 1 else 0.0,
        'problems': ep.problems,
    }


@stops_cleanly('bag_info')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='bag_info', description='Summarize nerfdyn cell bags (rosbag2 MCAP).')
    p.add_argument('bags', nargs='+', help='bag directories')
    p.add_argument('--json', action='store_true', help='print JSON instead of a table')
    args = p.parse_args(argv)
    rc = 0
    for bag in args.bags:
        try:
            s = summarize(bag)
        except (OSError, ValueError) as exc:
            print(f'bag_info: {bag}: {exc}', file=sys.stderr)
            rc = 1
            continue
        if args.json:
            print(json.dumps(s))
            continue
        print(f'{s["bag"]} ({s["source"]}): {s["frames"]} frames over {s["duration_s"]:.2f} s, '
              f'{s["incomplete_frames"]} incomplete, cameras {", ".join(s["cameras"])}')
        width = max((len(t) for t in s['topics']), default=0)
        for topic, n in s['topics'].items():
            print(f'  {topic:<{width}}  {n}')
        for problem in s['problems']:
            print(f'  DAMAGED: {problem}')
            rc = 1
    return rc


if __name__ == '__main__':
    sys.exit(main())
