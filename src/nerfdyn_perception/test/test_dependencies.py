"""Dependency direction (docs/design.md): the pure modules import neither rclpy nor nerfdyn_sim.

That the nodes import without the simulator at all is tests/test_no_simulator.py.
"""

from __future__ import annotations

import subprocess
import sys

PURE = ['nerfdyn_perception.masks', 'nerfdyn_perception.observation', 'nerfdyn_perception.image_codec',
        'nerfdyn_perception.node_stats', 'nerfdyn_perception.hsv_tool', 'nerfdyn_common.calibration',
        'nerfdyn_common.cell', 'nerfdyn_common.commands', 'nerfdyn_common.latents', 'nerfdyn_common.status',
        'nerfdyn_common.topics']


def test_pure_modules_import_neither_rclpy_nor_the_sim():
    code = ('import sys\n'
            + ''.join(f'import {m}\n' for m in PURE)
            + "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'nerfdyn_sim', 'torch'))\n"
            + 'print(bad)\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == '[]', out.stdout
