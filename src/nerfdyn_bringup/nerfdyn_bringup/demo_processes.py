"""Process control for the demo: a free DDS domain, the graph's environment, the launcher command line, and
the last resort against nodes that outlive their launcher."""

from __future__ import annotations

import argparse
import contextlib
import os
import random
import re
import signal
import socket
from collections.abc import Callable, Mapping
from pathlib import Path

DISCOVERY_RANGES = ('LOCALHOST', 'SUBNET', 'OFF', 'SYSTEM_DEFAULT')
DOMAIN_ID_RANGE = (1, 101)      # ids whose Fast DDS ports stay below the ephemeral range on Linux


def domain_ports(domain_id: int) -> tuple[int, int]:
    """The RTPS well-known ports of a domain (multicast discovery, participant 0's unicast discovery)."""
    base = 7400 + 250 * domain_id
    return base, base + 10


def _udp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(('0.0.0.0', port))
        except OSError:
            return False
    return True


def choose_domain_id(env: Mapping[str, str], requested: int | None = None, rng: random.Random | None = None,
                     in_use: Callable[[int], bool] | None = None, tries: int = 50) -> int:
    """``requested``, else ``$ROS_DOMAIN_ID``, else a random id in 1..101 whose participant-0 port is free.

    "Free" is a hint, not a lock: a participant of another graph on this machine binds that port.
    """
    if requested is not None:
        return requested
    if env.get('ROS_DOMAIN_ID', '').strip():
        return int(env['ROS_DOMAIN_ID'])
    rng = rng or random.Random()
    in_use = in_use or (lambda d: not _udp_port_free(domain_ports(d)[1]))
    lo, hi = DOMAIN_ID_RANGE
    candidate = rng.randint(lo, hi)
    for _ in range(tries):
        if not in_use(candidate):
            return candidate
        candidate = rng.randint(lo, hi)
    return candidate


def graph_env(base: Mapping[str, str], domain_id: int, discovery_range: str, ros_home: Path) -> dict[str, str]:
    """The environment of the graph's processes (and of the monitor)."""
    env = dict(base)
    env.update({
        'ROS_DOMAIN_ID': str(domain_id),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': discovery_range,
        'ROS_HOME': str(ros_home),
        'PYTHONUNBUFFERED': '1',
        'RCUTILS_LOGGING_BUFFERED_STREAM': '0',
    })
    return env


def launch_command(launcher: str, args: argparse.Namespace, log_dir: Path) -> list[str]:
    n = args.image_size
    # Options before the target: the launcher's argparse takes the file and name:=value items as one list.
    return [launcher, '--log-dir', str(log_dir), 'nerfdyn_bringup', 'sim_demo.launch.yaml', f'task:={args.task}',
            f'image_width:={n}', f'image_height:={n}', f'rate_hz:={float(args.rate)!r}', *args.launch_args]


_STARTED_RE = re.compile(r'^\[launch\] started (\S+) \(pid (\d+)\)', re.M)


def started_processes(launch_log: str) -> dict[str, int]:
    """label -> pid of what the launcher says it started (``[launch] started sim_node (pid 123): ...``)."""
    return {m.group(1): int(m.group(2)) for m in _STARTED_RE.finditer(launch_log)}


def kill_leftover_nodes(launch_log: Path, say: Callable[[str], None]) -> None:
    """Last resort when the launcher died without stopping its nodes: SIGKILL their process groups."""
    try:
        text = launch_log.read_text(errors='replace')
    except OSError:
        return
    for label, pid in started_processes(text).items():
        if _group_leader_alive(pid):
            say(f'demo: {label} (pid {pid}) outlived the launcher: SIGKILL')
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)


def _group_leader_alive(pid: int) -> bool:
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return False
    return fields[0] not in 'ZX' and int(fields[2]) == pid
