#!/usr/bin/env python3
"""The main demo for now: run ``sim_node``, drive the pusher, ``record`` a bag, and report.

Starts ``sim_node`` and ``record`` as separate processes in an isolated ROS 2 graph, pushes
objects around with the data-collection heuristic (it reads ``/sim/object_poses``, as the paper's
data collection does), stops the recorder with SIGINT and writes into ``--out``: the bag, a
contact sheet of the four cameras at the first and last frame (PNG) and a JSON summary.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.executors import SingleThreadedExecutor
from tqdm import tqdm

from nerfdyn_common.dataset import load_episode
from nerfdyn_common.messages import RELIABLE as RELIABLE_CLASS
from nerfdyn_common.messages import pose_to_array
from nerfdyn_common.processes import RosGraph
from nerfdyn_common.topics import CMD_POSE_TOPIC, OBJECT_POSES_TOPIC, PUSHER_POSE_TOPIC, qos_profile
from nerfdyn_sim.cell import CellConfig
from nerfdyn_sim.datagen import heuristic_push

RELIABLE = qos_profile(RELIABLE_CLASS)


def contact_sheet(first: np.ndarray, last: np.ndarray, scale: int) -> np.ndarray:
    """(2H', 4W', 3) BGR image: top row the first frame's four views, bottom row the last frame's."""
    rows = [np.concatenate(list(views), axis=1) for views in (first, last)]
    sheet = np.concatenate(rows, axis=0)
    sheet = cv2.resize(sheet, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    return cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)


def drive(graph: RosGraph, seconds: float, push_hz: float, seed: int) -> int:
    """Push objects around for ``seconds``; returns the number of commands sent."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=graph.domain_id)
    node = rclpy.create_node('nerfdyn_demo_driver', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    state: dict[str, np.ndarray] = {}
    node.create_subscription(PoseArray, OBJECT_POSES_TOPIC,
                             lambda m: state.__setitem__('objects', np.array([pose_to_array(p) for p in m.poses])),
                             RELIABLE)
    node.create_subscription(PoseStamped, PUSHER_POSE_TOPIC,
                             lambda m: state.__setitem__('pusher', pose_to_array(m.pose)), RELIABLE)
    pub = node.create_publisher(PoseStamped, CMD_POSE_TOPIC, RELIABLE)
    limits = CellConfig().limits()
    rng = np.random.default_rng(seed)
    sent, target, command = 0, 0, None
    try:
        deadline = time.monotonic() + 20.0
        while ('pusher' not in state or pub.get_subscription_count() == 0) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if 'pusher' not in state:
            raise TimeoutError('no /sim/pusher_pose from sim_node within 20 s')
        command = state['pusher'][:3].copy()
        command[2] = limits.push_height
        end = time.monotonic() + seconds
        with tqdm(total=int(seconds), unit='s', desc='recording') as bar:
            next_push = time.monotonic()
            while (now := time.monotonic()) < end:
                executor.spin_once(timeout_sec=0.02)
                bar.n = min(int(seconds), int(seconds - (end - now)))
                bar.refresh()
                if now < next_push or 'objects' not in state:
                    continue
                next_push = now + 1.0 / push_hz
                step, target = heuristic_push(rng, command, state['objects'][:, :2], target, limits, 0.3)
                if step is None:
                    continue
                msg = PoseStamped()
                msg.header.frame_id = 'world'
                msg.header.stamp = node.get_clock().now().to_msg()
                msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, step)
                msg.pose.orientation.w = 1.0
                pub.publish(msg)
                command = step
                sent += 1
    finally:
        executor.remove_node(node)
        node.destroy_node()
        rclpy.shutdown(context=context)
    return sent


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description='sim_node + record demo: drive the pusher, record a bag, report.')
    p.add_argument('--out', default='reports/demo', help='report folder (default reports/demo)')
    p.add_argument('--seconds', type=float, default=8.0, help='recording length (default 8 s)')
    p.add_argument('--rate', type=float, default=10.0, help='camera rate in Hz (default 10)')
    p.add_argument('--push-hz', type=float, default=4.0, help='pusher commands per second (default 4)')
    p.add_argument('--objects', type=int, default=4, help='boxes in the scene (default 4)')
    p.add_argument('--seed', type=int, default=0, help='scene seed (default 0)')
    p.add_argument('--width', type=int, default=64, help='image width (default 64)')
    p.add_argument('--height', type=int, default=64, help='image height (default 64)')
    p.add_argument('--show-panda', action='store_true', help='render the Panda (slower)')
    args = p.parse_args(argv)

    out = Path(args.out).resolve()
    run = out / time.strftime('%Y%m%d-%H%M%S')
    graph = RosGraph(run / 'logs')
    bag = run / 'bag'
    t0 = time.monotonic()
    try:
        print(f'demo: starting sim_node ({args.objects} objects, {args.width}x{args.height} at {args.rate} Hz)')
        sim = graph.start('nerfdyn_sim', 'sim_node', '--ros-args', '-p', f'rate_hz:={args.rate}',
                          '-p', f'num_objects:={args.objects}', '-p', f'seed:={args.seed}',
                          '-p', f'image_width:={args.width}', '-p', f'image_height:={args.height}',
                          '-p', f'show_panda:={str(args.show_panda).lower()}')
        graph.wait_for_log(sim, 'cell ready', timeout=60)
        rec = graph.start('nerfdyn_sim', 'record', '--out', str(bag))
        graph.wait_for_log(rec, 'record: first message', timeout=30)
        sent = drive(graph, args.seconds, args.push_hz, args.seed)
        rec.stop()
        print('record: closed' + rec.log().split('record: closed', 1)[-1].rstrip())
    except TimeoutError as exc:
        print(f'demo: {exc}', file=sys.stderr)
        return 1
    finally:
        graph.stop_all()

    episode = load_episode(bag)
    sheet = run / 'cameras_first_last.png'
    cv2.imwrite(str(sheet), contact_sheet(episode.frames[0].images, episode.frames[-1].images,
                                          max(1, 256 // args.height)))
    moved = np.linalg.norm(episode.frames[-1].object_poses[:, :2] - episode.frames[0].object_poses[:, :2], axis=1)
    summary = {
        'bag': str(bag),
        'seconds': args.seconds,
        'wall_seconds': time.monotonic() - t0,
        'commands_sent': sent,
        'frames': len(episode.frames),
        'topics': episode.topic_counts,
        'objects': episode.frames[0].object_names,
        'object_displacement_m': [round(float(d), 4) for d in moved],
        'contact_sheet': str(sheet),
    }
    (run / 'summary.json').write_text(json.dumps(summary, indent=2))
    print(f'demo: {len(episode.frames)} frames, {sent} pushes, objects moved {summary["object_displacement_m"]} m')
    print(f'demo: report in {run}  (bag, cameras_first_last.png, summary.json)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
