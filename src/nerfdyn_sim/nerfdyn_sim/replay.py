"""``replay BAG``: publish a recorded bag with its original timing (``--rate``, ``--loop``).

Messages go out as recorded (serialized CDR), with their original header stamps, on QoS matching
the live graph: images and camera_info best effort, the scene latched, everything else reliable.
A damaged bag is replayed up to the damage, with a warning. SIGINT or SIGTERM (a second one changes
nothing) ends it with exit code 0 and the per-topic counts.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import rclpy
import rclpy.executors
from rclpy.node import Node

from nerfdyn_common.node_runner import StopSignals, guarded_publisher, shut_down
from nerfdyn_sim import messages as m
from nerfdyn_sim.dataset import iter_messages, list_topics
from nerfdyn_sim.ros_types import qos_profile, rclpy_message_class


def qos_for(topic: str, msgtype: str):
    if msgtype in (m.IMAGE, m.CAMERA_INFO):
        return qos_profile(m.SENSOR)
    if topic == m.SCENE_TOPIC:
        return qos_profile(m.LATCHED)
    return qos_profile(m.RELIABLE, reliable_depth=100)


class Replayer(Node):
    def __init__(self, topics: list[str] | None) -> None:
        super().__init__('nerfdyn_replay')
        self._topics = set(topics) if topics else None
        self._pubs: dict = {}
        self.counts: dict[str, int] = {}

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

    def has_subscribers(self) -> bool:
        return any(pub.get_subscription_count() > 0 for pub in self._pubs.values())

    def publish(self, topic: str, msgtype: str, data: bytes) -> None:
        pub = self.publisher_for(topic, msgtype)
        if pub is not None and pub.publish(data):
            self.counts[topic] += 1


def play_once(node: Replayer, bag: Path, rate: float, executor) -> list[str]:
    """Publish the bag once in real time / ``rate``. Returns the problems met (damage)."""
    problems: list[str] = []
    start_wall, start_log = time.monotonic(), None
    for msg in iter_messages(bag, problems):
        if start_log is None:
            start_log = msg.log_time_ns
        due = start_wall + (msg.log_time_ns - start_log) / 1e9 / rate
        while (wait := due - time.monotonic()) > 0:
            executor.spin_once(timeout_sec=min(wait, 0.05))
        node.publish(msg.topic, msg.msgtype, msg.data)
    return problems


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='replay', description='Publish a rosbag2 MCAP bag with its original timing.')
    p.add_argument('bag', help='bag directory (or a single .mcap file)')
    p.add_argument('--rate', type=float, default=1.0, help='playback speed factor (default 1.0)')
    p.add_argument('--loop', action='store_true', help='start over at the end, until Ctrl-C')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='publish only these topics')
    p.add_argument('--delay', type=float, default=0.5,
                   help='seconds between creating the publishers and playing (discovery; default 0.5)')
    p.add_argument('--wait-for-subscriber', type=float, default=0.0, metavar='TIMEOUT',
                   help='before playing, wait up to TIMEOUT s until some node subscribes to a bag topic')
    return p


def main(argv: list[str] | None = None) -> int:
    args, ros_args = build_parser().parse_known_args(argv)
    if args.rate <= 0:
        print('replay: --rate must be > 0', file=sys.stderr)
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
    rc = 0
    try:
        rclpy.init(args=ros_args)
        node = Replayer(args.topics)
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        # Create every publisher first so subscribers can discover them before the first message.
        topics = list_topics(bag)
        for topic, msgtype in topics.items():
            node.publisher_for(topic, msgtype)
        print(f'replay: playing {bag} ({len(topics)} topics, rate {args.rate:g}{", looped" if args.loop else ""})',
              flush=True)
        start = time.monotonic()
        while time.monotonic() < start + args.wait_for_subscriber and not node.has_subscribers():
            executor.spin_once(timeout_sec=0.05)
        while time.monotonic() < start + args.delay:
            executor.spin_once(timeout_sec=0.05)
        while True:
            problems = play_once(node, bag, args.rate, executor)
            for p in problems:
                node.get_logger().warn(f'bag damaged, replayed up to the damage: {p}')
            if not args.loop:
                break
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    except ValueError as exc:
        print(f'replay: {exc}', file=sys.stderr)
        rc = 1
    finally:
        stop.stopping = True
        if node is not None:
            print('replay: published ' + ', '.join(f'{t}: {n}' for t, n in node.counts.items()))
        shut_down(node)
    return rc


if __name__ == '__main__':
    sys.exit(main())
