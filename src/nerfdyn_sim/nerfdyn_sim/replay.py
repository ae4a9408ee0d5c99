"""``replay BAG``: publish a recorded bag with its original timing (``--rate``, ``--loop``, ``--clock``,
``--restamp``), the way ``ros2 bag play`` does.

Messages go out as recorded (serialized CDR), with their original header stamps, on QoS matching
the live graph: images and camera_info best effort, the scene latched, everything else reliable.
``--clock`` also publishes rosgraph_msgs/Clock on /clock from the bag's time (receive time, scaled by
``--rate``), for nodes started with ``use_sim_time:=true``; ``--restamp`` rewrites every header stamp
onto the current time (the published clock with ``--clock``, else the system time), keeping the
spacing and equal stamps equal. With ``--loop`` each pass starts the bag's time (and, without
``--restamp``, its stamps) over, one frame period after the last: the nodes see a jump back in time
and start afresh (a bag shorter than their ``time_jump_tolerance_s`` is not seen as one). Topics are renamed
with ``--ros-args -r FROM:=TO``. A damaged bag is replayed up to the damage, with a warning. SIGINT or
SIGTERM (a second one changes nothing) ends it with exit code 0 and the per-topic counts.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
import rclpy.executors
from builtin_interfaces.msg import Time
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from nerfdyn_common import messages as m
from nerfdyn_common.clean_stop import StopSignals
from nerfdyn_common.dataset import iter_messages, list_topics
from nerfdyn_common.node_runner import guarded_publisher, shut_down
from nerfdyn_common.topics import qos_profile, rclpy_message_class


def qos_for(topic: str, msgtype: str):
    if msgtype in (m.IMAGE, m.CAMERA_INFO):
        return qos_profile(m.SENSOR)
    if topic == m.SCENE_TOPIC:
        return qos_profile(m.LATCHED)
    return qos_profile(m.RELIABLE, reliable_depth=100)


CLOCK_TOPIC = '/clock'
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)   # matches best-effort subscribers too
DEFAULT_CLOCK_HZ = 40.0   # as ros2 bag play


class Replayer(Node):
    """The publishers, /clock and the stamp rewriting of one replay."""

    def __init__(self, topics: list[str] | None, clock_hz: float | None = None, restamp: bool = False) -> None:
        super().__init__('nerfdyn_replay')
        self._topics = set(topics) if topics else None
        self._pubs: dict = {}
        self.counts: dict[str, int] = {}
        self.restamp = restamp
        self.clock_period_s = 1.0 / clock_hz if clock_hz else None
        self._clock_pub = guarded_publisher(self, Clock, CLOCK_TOPIC, CLOCK_QOS) if clock_hz else None
        self._last_clock_s = -float('inf')
        self.bag_now_ns: int | None = None     # the bag time now (what /clock says)
        self._origin: tuple[int, int, float] = (0, 0, 1.0)   # (current time, bag time, rate) at the pass start
        self.clocks = 0

    def now_ns(self) -> int:
        """The current time: the published bag time with --clock, else the system time."""
        if self._clock_pub is not None and self.bag_now_ns is not None:
            return self.bag_now_ns
        return time.time_ns()

    def start_pass(self, bag_start_ns: int, rate: float) -> None:
        """A pass begins at bag time ``bag_start_ns``: /clock goes (back) there, restamping starts at now."""
        self.set_bag_time(bag_start_ns, force=True)
        self._origin = (self.now_ns(), bag_start_ns, rate)

    def set_bag_time(self, bag_ns: int, force: bool = False) -> None:
        """The bag time now; published on /clock when due (every clock period, or ``force``)."""
        self.bag_now_ns = int(bag_ns)
        if self._clock_pub is None:
            return
        now = time.monotonic()
        if force or now - self._last_clock_s >= self.clock_period_s:
            self._last_clock_s = now
            if self._clock_pub.publish(Clock(clock=Time(sec=self.bag_now_ns // 1_000_000_000,
                                                              nanosec=self.bag_now_ns % 1_000_000_000))):
                self.clocks += 1

    def new_stamp(self, stamp_ns: int) -> int:
        """--restamp: a recorded stamp moved onto the current time, its distance to the pass start scaled."""
        now0, bag0, rate = self._origin
        return now0 + round((stamp_ns - bag0) / rate)

    def publisher_for(self, topic: str, msgtype: str):
        """The topic's publisher (created on first use); ``None`` for a topic not selected."""
        if self._topics is not None and topic not in self._topics:
            return None
        pub = self._pubs.get(topic)
        if pub is None:
            # guarded: a message going out while rclpy shuts down (SIGTERM) is dropped, not an error
            pub = self._pubs[topic] = guarded_publisher(self, rclpy_message_class(msgtype), topic,
                                                        qos_for(topic, msgtype))
            self.counts[topic] = 0
        return pub

    def published_topics(self) -> list[str]:
        """The bag topics this replay publishes (bag names)."""
        return sorted(self._pubs)

    def unsubscribed(self, topics: list[str] | None = None) -> list[str]:
        """The bag topics among ``topics`` (bag names; None: any bag topic) that no node subscribes to yet;
        with ``topics`` None, [] as soon as one topic has a subscriber."""
        if topics is None:
            if any(pub.get_subscription_count() > 0 for pub in self._pubs.values()):
                return []
            return sorted(self._pubs)
        return [t for t in topics if t not in self._pubs or self._pubs[t].get_subscription_count() == 0]

    def publish(self, topic: str, msgtype: str, data: bytes) -> None:
        pub = self.publisher_for(topic, msgtype)
        if pub is None:
            return
        if self.restamp:
            data = m.restamp_cdr(data, msgtype, self.new_stamp)
        if pub.publish(data):
            self.counts[topic] += 1


def play_once(node: Replayer, bag: Path, rate: float, executor) -> tuple[list[str], float]:
    """Publish the bag once in real time / ``rate``. Returns the problems met (damage) and the bag's median
    time between two distinct message times (s, 0 if it has one), its frame period."""
    problems: list[str] = []
    start_wall, start_log = time.monotonic(), None
    poll_s = min(0.05, node.clock_period_s or 0.05)
    gaps: list[int] = []
    for msg in iter_messages(bag, problems):
        if start_log is None:
            start_log = last_log = msg.log_time_ns
            node.start_pass(start_log, rate)
        if msg.log_time_ns > last_log:
            gaps.append(msg.log_time_ns - last_log)
            last_log = msg.log_time_ns
        due = start_wall + (msg.log_time_ns - start_log) / 1e9 / rate
        while (wait := due - time.monotonic()) > 0:
            node.set_bag_time(start_log + round((time.monotonic() - start_wall) * rate * 1e9))
            executor.spin_once(timeout_sec=min(wait, poll_s))
        node.set_bag_time(msg.log_time_ns)
        node.publish(msg.topic, msg.msgtype, msg.data)
    return problems, float(np.median(gaps)) * 1e-9 if gaps else 0.0


def spin_for(executor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while (wait := end - time.monotonic()) > 0:
        executor.spin_once(timeout_sec=min(wait, 0.05))


EPILOG = """\
ROS arguments go after --ros-args, as for any ROS 2 program; -r renames topics, e.g. a bag's camera
topics onto a driver's names:
  replay BAG --loop --clock --ros-args -r /cam0/image_raw:=/camera0/color/image_raw \\
      -r /cam0/camera_info:=/camera0/color/camera_info
Nodes that should follow the bag's time (--clock) run with use_sim_time:=true."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='replay', description='Publish a rosbag2 MCAP bag with its original timing.',
                                epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('bag', help='bag directory (or a single .mcap file)')
    p.add_argument('--rate', type=float, default=1.0, help='playback speed factor (default 1.0)')
    p.add_argument('--loop', action='store_true', help='start over at the end, until Ctrl-C (each pass starts '
                                                       "the bag's time over: a jump back for the nodes)")
    p.add_argument('--clock', type=float, nargs='?', const=DEFAULT_CLOCK_HZ, default=None, metavar='HZ',
                   help="publish /clock (rosgraph_msgs/Clock) from the bag's time, HZ times a second (default "
                        f'{DEFAULT_CLOCK_HZ:g}) and at every message; for nodes with use_sim_time:=true')
    p.add_argument('--restamp', action='store_true',
                   help='rewrite header stamps onto the current time (the /clock time with --clock, else the '
                        'system time), keeping their spacing')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='publish only these topics')
    p.add_argument('--delay', type=float, default=0.5,
                   help='seconds between creating the publishers and playing (discovery; default 0.5)')
    p.add_argument('--wait-for-subscriber', type=float, default=0.0, metavar='TIMEOUT',
                   help='before playing, wait up to TIMEOUT s until some node subscribes to a bag topic (to each '
                        'of --wait-topics, if given); then play, with a warning naming the topics still unheard')
    p.add_argument('--wait-topics', nargs='+', metavar='TOPIC',
                   help='with --wait-for-subscriber: the bag topics (their names in the bag, before -r) that must '
                        'each have a subscriber, e.g. every camera image topic a mask_node reads')
    return p


def main(argv: list[str] | None = None) -> int:
    ros_args = ['replay', *(sys.argv[1:] if argv is None else argv)]
    args = build_parser().parse_args(remove_ros_args(ros_args)[1:])
    if args.rate <= 0:
        print('replay: --rate must be > 0', file=sys.stderr)
        return 2
    if args.clock is not None and args.clock <= 0:
        print('replay: --clock HZ must be > 0', file=sys.stderr)
        return 2
    if args.wait_topics and args.wait_for_subscriber <= 0:
        print('replay: --wait-topics needs --wait-for-subscriber TIMEOUT (> 0 s)', file=sys.stderr)
        return 2
    bag = Path(args.bag)
    if not bag.exists():
        print(f'replay: {bag} does not exist', file=sys.stderr)
        return 2
    # The first signal ends the replay (KeyboardInterrupt); later ones are ignored, to the end of the process.
    with StopSignals(restore=False) as stop:
        return _replay(args, bag, ros_args, stop)


def _replay(args: argparse.Namespace, bag: Path, ros_args: list[str], stop: StopSignals) -> int:
    node: Replayer | None = None
    rc, passes = 0, 0
    try:
        rclpy.init(args=ros_args)
        node = Replayer(args.topics, args.clock, args.restamp)
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        # Create every publisher first so subscribers can discover them before the first message.
        topics = list_topics(bag)
        for topic, msgtype in topics.items():
            node.publisher_for(topic, msgtype)
        how = ''.join(f', {w}' for w, on in (('looped', args.loop), ('/clock', args.clock), ('restamped', args.restamp))
                      if on)
        print(f'replay: playing {bag} ({len(topics)} topics, rate {args.rate:g}{how})', flush=True)
        start = time.monotonic()
        unknown = sorted(set(args.wait_topics or ()) - set(node.published_topics()))
        if unknown:
            raise ValueError(f'--wait-topics {" ".join(unknown)}: not published from this bag (its topics: '
                             f'{", ".join(node.published_topics())})')
        if args.wait_for_subscriber > 0:
            waiting = node.unsubscribed(args.wait_topics)
            while waiting and time.monotonic() < start + args.wait_for_subscriber:
                executor.spin_once(timeout_sec=0.05)
                waiting = node.unsubscribed(args.wait_topics)
            if waiting:
                node.get_logger().warn(f'no subscriber after {args.wait_for_subscriber:g} s on '
                                       f'{", ".join(waiting)}; playing anyway')
        spin_for(executor, start + args.delay - time.monotonic())
        while True:
            passes += 1
            problems, period_s = play_once(node, bag, args.rate, executor)
            for p in problems:
                node.get_logger().warn(f'bag damaged, replayed up to the damage: {p}')
            print(f'replay: pass {passes} done', flush=True)
            if not args.loop:
                break
            # the next pass one frame period later, as the bag's own frames: its first frame does not
            # overtake the last one on its way through the graph
            spin_for(executor, period_s / args.rate)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    except ValueError as exc:
        print(f'replay: {exc}', file=sys.stderr)
        rc = 1
    finally:
        stop.stopping = True
        if node is not None:
            counts = [f'{t}: {n}' for t, n in node.counts.items()]
            if args.clock:
                counts.append(f'{CLOCK_TOPIC}: {node.clocks}')
            print('replay: published ' + ', '.join(counts) + f' ({passes} pass(es))')
        shut_down(node)
    return rc


if __name__ == '__main__':
    sys.exit(main())
