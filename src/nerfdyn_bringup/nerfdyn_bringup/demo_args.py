"""The demo's command line: options, defaults and their checks."""

from __future__ import annotations

import argparse
import datetime
import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from nerfdyn_bringup.demo_processes import DISCOVERY_RANGES
from nerfdyn_planner.tasks import DEFAULT_TASK, default_task_path

DEFAULT_TIMEOUT_S = 900.0
DEFAULT_STARTUP_TIMEOUT_S = 300.0
DEFAULT_HOLD_S = 2.0


def default_out_dir(now: datetime.datetime | None = None) -> Path:
    return Path('reports') / 'demo' / (now or datetime.datetime.now()).strftime('%Y%m%d-%H%M%S')


def _positive(kind: type, what: str, upper: float | None = None) -> Callable[[str], Any]:
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{what}: expected a number, got {text!r}') from None
        if not (value > 0 and math.isfinite(value)) or (upper is not None and value > upper):
            bound = f' and at most {upper:g}' if upper is not None else ''
            raise argparse.ArgumentTypeError(f'{what}: must be positive{bound}, got {text!r}')
        return value
    return parse


def _domain_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected an integer, got {text!r}') from None
    if not 0 <= value <= 232:
        raise argparse.ArgumentTypeError(f'ROS_DOMAIN_ID must be in 0..232, got {value}')
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='demo', formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The planning demo: sim_node, mask_node, model_node and planner_node as separate processes '
                    '(sim_demo.launch.yaml) on a box-sorting task, until it is solved or the time limit; writes '
                    'report.json, demo.gif and final.png.',
        epilog='extra name:=value arguments are passed to sim_demo.launch.yaml (e.g. seed:=3 params_file:=FILE).\n'
               'exit status: 0 solved, 1 not solved (timeout, planner gave up, a node died, Ctrl-C), 2 start-up '
               'error')
    p.add_argument('--task', type=Path, default=None,
                   help=f'task YAML with an initial scene (default: nerfdyn_planner\'s config/tasks/{DEFAULT_TASK})')
    p.add_argument('--timeout', type=_positive(float, '--timeout'), default=DEFAULT_TIMEOUT_S, metavar='S',
                   help=f'give up after this many seconds, start-up included (default {DEFAULT_TIMEOUT_S:g})')
    p.add_argument('--startup-timeout', type=_positive(float, '--startup-timeout'), default=DEFAULT_STARTUP_TIMEOUT_S,
                   metavar='S', help='start-up error when planner_node has not reported within this many seconds '
                                     f'(default {DEFAULT_STARTUP_TIMEOUT_S:g})')
    p.add_argument('--out', type=Path, default=None, metavar='DIR',
                   help='report folder (default reports/demo/<YYYYmmdd-HHMMSS>); must not hold a report.json yet')
    p.add_argument('--image-size', type=_positive(int, '--image-size', 4096), default=128, metavar='N',
                   help='sim camera images are N x N pixels (default 128; the model resizes to its own input)')
    p.add_argument('--rate', type=_positive(float, '--rate', 120.0), default=10.0, metavar='HZ',
                   help='sim camera frame rate (default 10)')
    p.add_argument('--camera', default='cam0', help='camera shown in the frames (default cam0)')
    p.add_argument('--fps', type=_positive(float, '--fps', 30.0), default=2.0,
                   help='frames recorded per second at most (default 2)')
    p.add_argument('--frame-height', type=_positive(int, '--frame-height', 2048), default=384, metavar='PX',
                   help='height of the camera and render panels in the frames (default 384)')
    p.add_argument('--max-frames', type=_positive(int, '--max-frames', 100000), default=300, metavar='N',
                   help='GIF frames kept at most: beyond, every other frame is dropped (default 300)')
    p.add_argument('--gif-frame-ms', type=_positive(int, '--gif-frame-ms', 10000), default=150, metavar='MS',
                   help='display time of one GIF frame (default 150; the caption has the real time)')
    p.add_argument('--hold', type=_positive(float, '--hold'), default=DEFAULT_HOLD_S, metavar='S',
                   help=f'success must hold this many seconds (default {DEFAULT_HOLD_S:g})')
    p.add_argument('--domain-id', type=_domain_id, default=None, metavar='D',
                   help='ROS_DOMAIN_ID of the graph (default: $ROS_DOMAIN_ID if set, else a random unused-looking id)')
    p.add_argument('--discovery-range', type=str.upper, choices=DISCOVERY_RANGES, default=None,
                   help='ROS_AUTOMATIC_DISCOVERY_RANGE of the graph (default: $ROS_AUTOMATIC_DISCOVERY_RANGE if set, '
                        'else LOCALHOST: nothing leaves the machine)')
    p.add_argument('launch_args', nargs='*', metavar='name:=value', help='more sim_demo.launch.yaml arguments')
    return p


RESERVED_LAUNCH_ARGS = ('task', 'image_width', 'image_height', 'rate_hz')


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse and check the command line (argparse exits with status 2 on an error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    for item in args.launch_args:
        name, sep, _ = item.partition(':=')
        if not sep or not re.fullmatch(r'[A-Za-z_][A-Za-z0-9_]*', name):
            parser.error(f'launch arguments are name:=value, got {item!r}')
        if name in RESERVED_LAUNCH_ARGS:
            option = {'task': '--task', 'rate_hz': '--rate'}.get(name, '--image-size')
            parser.error(f'{name}:= is set by the demo; use {option}')
    if not re.fullmatch(r'[A-Za-z_][A-Za-z0-9_]*', args.camera):
        parser.error(f'--camera: expected a camera name like cam0, got {args.camera!r}')
    args.task = (args.task or default_task_path()).expanduser().resolve()
    args.out = (args.out or default_out_dir()).expanduser().resolve()
    return args
