"""Dependency direction (DESIGN.md §4): the pure modules import neither rclpy nor nerfdyn_sim."""

from __future__ import annotations

import subprocess
import sys

PURE = ['masks', 'calibration', 'observation', 'image_codec', 'node_stats', 'hsv_tool']


def test_pure_modules_import_neither_rclpy_nor_the_sim():
    code = ('import sys\n'
            + ''.join(f'import nerfdyn_perception.{m}\n' for m in PURE)
            + "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'nerfdyn_sim'))\n"
            + 'print(bad)\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == '[]', out.stdout


def test_mask_node_does_not_import_the_sim():
    code = ('import sys\nimport nerfdyn_perception.mask_node\n'
            "print(sorted(m for m in sys.modules if m.startswith('nerfdyn_sim')))\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == '[]', out.stdout
