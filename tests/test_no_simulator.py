"""A real cell has no simulator: the planner, model and perception nodes import with nerfdyn_sim and pybullet
hidden, and the tool that needs the simulator (plan_benchmark) says what is missing."""

from __future__ import annotations

import subprocess
import sys

import pytest

# Installed first in a fresh interpreter: any import of nerfdyn_sim or pybullet fails as if not installed.
HIDE_SIMULATOR = '''
import importlib.abc, sys
class HideSimulator(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('nerfdyn_sim', 'pybullet', 'pybullet_data'):
            raise ModuleNotFoundError(f'No module named {name!r} (hidden by the test)', name=name)
        return None
sys.meta_path.insert(0, HideSimulator())
'''

NODE_MODULES = [
    'nerfdyn_perception.mask_node', 'nerfdyn_perception.hsv_tool', 'nerfdyn_perception.observation_subscriber',
    'nerfdyn_model.model_node', 'nerfdyn_model.data', 'nerfdyn_model.evaluate', 'nerfdyn_model.train_dynamics',
    'nerfdyn_planner.planner_node', 'nerfdyn_planner.plan_benchmark', 'nerfdyn_planner.markers',
    'nerfdyn_common.dataset', 'nerfdyn_common.processes', 'nerfdyn_common.node_kit',
]


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-c', HIDE_SIMULATOR + code], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize('module', NODE_MODULES)
def test_imports_without_the_simulator(module):
    out = _run(f'import {module}\n'
               "print(sorted(m for m in sys.modules if m.split('.')[0] in ('nerfdyn_sim', 'pybullet')))\n")
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == '[]'


def test_the_hiding_works():
    out = _run('import nerfdyn_sim.cell\n')
    assert out.returncode != 0 and 'hidden by the test' in out.stderr


def test_a_task_loads_and_plan_benchmark_says_what_is_missing():
    out = _run('from nerfdyn_planner.planner_node import default_task_path\n'
               'from nerfdyn_planner.tasks import load_task\n'
               'print(load_task(default_task_path()).name)\n'
               'from nerfdyn_planner.plan_benchmark import main\n'
               "sys.exit(main(['--tasks', '1']))\n")
    assert out.returncode == 2, out.stderr[-3000:]
    assert 'plan_benchmark: this needs the simulator' in out.stderr and 'nerfdyn_sim' in out.stderr
    assert 'Traceback' not in out.stderr
