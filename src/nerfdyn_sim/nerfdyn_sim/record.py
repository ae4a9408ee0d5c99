"""``record --out BAG``: write the cell's topics into a rosbag2 MCAP bag (no rosbag2 needed).

Messages are written as received (serialized CDR, as ``ros2 bag record`` does), stamped with their
receive time. SIGINT or SIGTERM closes the bag properly: every message handed to a callback is in
it, and the bag opens in any rosbag2 reader; more signals change nothing (exit code 0). Per-topic counts
are printed at the end.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

import rclpy
import rclpy.executors
import yaml
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from nerfdyn_common.bag import BagWriter
from nerfdyn_common.calibration import default_calibration_path
from nerfdyn_common.clean_stop import ignore_stop_signals
from nerfdyn_common.messages import MARKER_ARRAY, MARKERS_TOPIC, RELIABLE, TopicSpec, cell_topics
from nerfdyn_common.topics import qos_profile, rclpy_message_class


class Recorder(Node):
    """Subscribes raw (serialized) to each topic and appends every message to the bag."""

    def __init__(self, bag: BagWriter, topics: list[TopicSpec]) -> None:
        super().__init__('nerfdyn_record')
        self.bag = bag
        self._started = time.monotonic()
        self._silent = True
        for t in topics:
            qos = qos_profile(t.qos, reliable_depth=100)
            self.create_subscription(rclpy_message_class(t.msgtype), t.name, self._callback(t.name), qos, raw=True)

    def _callback(self, topic: str):
        def write(data: bytes) -> None:
            self.bag.write(topic, self.get_clock().now().nanoseconds, data)
            if self._silent:   # discovery can take a few seconds: say when data starts flowing
                self._silent = False
                print(f'record: first message ({topic}) after {time.monotonic() - self._started:.2f} s', flush=True)
        return write


def load_sidecar(calibration: str | None, object_table: str | None) -> tuple[dict, list[str]]:
    """The bag's sidecar (calibration, object table) and the camera names it implies."""
    sidecar: dict = {'source': 'record'}
    cameras = [f'cam{i}' for i in range(4)]
    cal_path = Path(calibration) if calibration else default_calibration_path()
    if cal_path.is_file():
        cal = yaml.safe_load(cal_path.read_text())
        sidecar['calibration'] = cal
        cameras = [c['name'] for c in cal.get('cameras', [])] or cameras
    elif calibration:
        raise FileNotFoundError(f'calibration file {cal_path} does not exist')
    if object_table:
        sidecar['object_table'] = yaml.safe_load(Path(object_table).read_text())
    return sidecar, cameras


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='record', description='Record the cell\'s topics into a rosbag2 MCAP bag.')
    p.add_argument('--out', required=True, help='bag directory to create (must not exist)')
    p.add_argument('--calibration', help='calibration YAML to store with the bag (default: the one sim_node '
                                         'writes, $ROS_HOME/nerfdyn/calibration.yaml, if present)')
    p.add_argument('--object-table', help='object table YAML to store with the bag')
    p.add_argument('--topics', nargs='+', metavar='TOPIC',
                   help='record only these of the cell\'s topics (default: all)')
    p.add_argument('--markers', action='store_true',
                   help=f"also record planner_node's {MARKERS_TOPIC} (visualization_msgs/MarkerArray)")
    p.add_argument('--duration', type=float, default=0.0, help='stop after this many seconds (default: until '
                                                               'SIGINT/SIGTERM)')
    return p


def main(argv: list[str] | None = None) -> int:
    args, ros_args = build_parser().parse_known_args(argv)
    try:
        sidecar, cameras = load_sidecar(args.calibration, args.object_table)
    except (OSError, yaml.YAMLError) as exc:
        print(f'record: {exc}', file=sys.stderr)
        return 2
    topics = cell_topics(cameras)
    if args.topics:
        unknown = set(args.topics) - {t.name for t in topics}
        if unknown:
            print(f'record: unknown topics {sorted(unknown)}; known: {[t.name for t in topics]}', file=sys.stderr)
            return 2
        topics = [t for t in topics if t.name in args.topics]
    if args.markers:
        topics.append(TopicSpec(MARKERS_TOPIC, MARKER_ARRAY, RELIABLE))

    stop = False

    def request_stop(signum, _frame) -> None:
        nonlocal stop
        stop = True

    # Our own handlers: the bag must be closed before the process exits, whichever signal arrives.
    rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    try:
        bag = BagWriter(args.out, topics, sidecar)
    except (FileExistsError, OSError) as exc:
        print(f'record: {exc}', file=sys.stderr)
        rclpy.shutdown()
        return 2
    node = Recorder(bag, topics)
    print(f'record: writing {len(topics)} topics to {args.out} (Ctrl-C to stop)', flush=True)
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    deadline = time.monotonic() + args.duration if args.duration > 0 else float('inf')
    try:
        while not stop and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        bag.close()
        executor.remove_node(node)
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    ignore_stop_signals()   # the bag is closed: a late Ctrl-C must not kill the process while it exits
    total = sum(bag.counts.values())
    print(f'record: closed {args.out}: {total} messages')
    width = max(len(t) for t in bag.counts)
    for topic, n in bag.counts.items():
        print(f'  {topic:<{width}}  {n}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
