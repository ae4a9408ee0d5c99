"""The launcher for real: sim_node (the shipped sim.launch.yaml) + mask_node at 64x64 in an isolated graph
(own ROS_DOMAIN_ID, localhost discovery, ROS_HOME in tmp, as tests/conftest.py's graphs), stopped with SIGINT
to the launcher alone: every child must be gone and the launcher must exit 0."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import textwrap
import time
from pathlib import Path

from nerfdyn_common.processes import RosGraph, executable

LAUNCH = """\
    launch:
      - group:
          - include:
              file: $(find-pkg-share nerfdyn_bringup)/launch/sim.launch.yaml
              arg:
                - {name: image_width, value: '64'}
                - {name: image_height, value: '64'}
                - {name: rate_hz, value: '10.0'}
      - node:
          pkg: nerfdyn_perception
          exec: mask_node
          name: mask_node
          output: screen
          param:
            - from: $(find-pkg-share nerfdyn_bringup)/config/sim_demo.yaml
            - {name: diagnostics_period, value: 0.5}
    """


def _alive(pid: int) -> bool:
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'


def _group_alive(pgid: int) -> bool:
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            with contextlib.suppress(OSError):
                fields = Path(f'/proc/{entry}/stat').read_text().rsplit(')', 1)[1].split()
                if int(fields[2]) == pgid and fields[0] != 'Z':
                    return True
    return False


def _wait_for(log: Path, pattern: str, proc: subprocess.Popen, timeout: float) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        text = log.read_text(errors='replace')
        if re.search(pattern, text, re.M):
            return text
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    raise AssertionError(f'no {pattern!r} within {timeout} s (launcher rc {proc.poll()}); output:\n'
                         + log.read_text(errors='replace'))


def test_launch_sim_and_mask_node_then_ctrl_c(tmp_path):
    graph = RosGraph(tmp_path)   # env only: unique ROS_DOMAIN_ID, LOCALHOST discovery, ROS_HOME in tmp
    launch_file = tmp_path / 'graph.launch.yaml'
    launch_file.write_text(textwrap.dedent(LAUNCH))
    log = tmp_path / 'launcher.out'
    t0 = time.monotonic()
    with open(log, 'wb') as out:
        launcher = subprocess.Popen([executable('nerfdyn_bringup', 'launch'), str(launch_file),
                                     '--log-dir', str(tmp_path / 'logs')],
                                    env=graph.env, stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path,
                                    start_new_session=True)
    children: dict[str, int] = {}
    try:
        _wait_for(log, r'^\[sim_node\] .*cell ready: 4 objects.* 64x64', launcher, timeout=40)
        text = _wait_for(log, r'^\[mask_node\] .*mask_node ready: 4 cameras', launcher, timeout=40)
        children = {m.group(1): int(m.group(2)) for m in re.finditer(r'started (\S+) \(pid (\d+)\)', text)}
        assert set(children) == {'sim_node', 'mask_node'}, text
        assert all(_alive(pid) for pid in children.values())
        ready_s = time.monotonic() - t0

        os.kill(launcher.pid, signal.SIGINT)   # the launcher only: it must forward to its children's groups
        rc = launcher.wait(timeout=15)
        text = log.read_text(errors='replace')
        assert rc == 0, text
        for name, pid in children.items():
            assert not _alive(pid) and not _group_alive(pid), f'{name} (pid {pid}) survived'
            assert f'stopped {name}: exit code 0' in text, text
        assert 'Traceback' not in text and 'SIGTERM' not in text, text
        assert (tmp_path / 'logs' / 'sim_node.log').read_text().count('cell ready') == 1
        assert (graph.ros_home / 'nerfdyn' / 'calibration.yaml').is_file()   # ROS_HOME reached the nodes
        print(f'both nodes ready after {ready_s:.1f} s, all stopped after {time.monotonic() - t0:.1f} s')
    finally:
        if launcher.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait(5)
        for pid in children.values():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)
