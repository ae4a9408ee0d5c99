"""The cell's constants are defined once (nerfdyn_common.cell): every shipped config and default agrees with them."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from nerfdyn_common import cell

SRC = Path(__file__).resolve().parents[2]
# params files with a planner_node section (its safety envelope repeats the cell's limits for a real cell to edit)
PLANNER_PARAMS = [SRC / 'nerfdyn_planner/config/planner_node.yaml', SRC / 'nerfdyn_bringup/config/sim_demo.yaml',
                  SRC / 'nerfdyn_bringup/config/real_cell.yaml']
TASKS = sorted((SRC / 'nerfdyn_planner/config/tasks').glob('*.yaml'))


def test_the_planner_step_is_the_cell_step_less_a_margin():
    assert 0 < cell.PLANNER_STEP_MARGIN < cell.MAX_STEP
    assert pytest.approx(cell.MAX_STEP - cell.PLANNER_STEP_MARGIN, abs=1e-12) == cell.PLANNER_MAX_STEP
    assert cell.PLANNER_MAX_STEP == 0.0195


@pytest.mark.parametrize('path', PLANNER_PARAMS, ids=lambda p: p.name)
def test_planner_params_files_agree_with_the_cell(path):
    params = yaml.safe_load(path.read_text())['planner_node']['ros__parameters']
    assert tuple(params['workspace_min']) == cell.WORKSPACE_XY[0]
    assert tuple(params['workspace_max']) == cell.WORKSPACE_XY[1]
    assert params['push_height'] == cell.PUSH_HEIGHT
    assert params['max_step'] == cell.PLANNER_MAX_STEP


@pytest.mark.parametrize('path', TASKS, ids=lambda p: p.name)
def test_task_workspaces_are_the_cell_workspace(path):
    ws = yaml.safe_load(path.read_text())['workspace']
    assert (tuple(ws['min']), tuple(ws['max'])) == cell.WORKSPACE_XY


def test_the_defaults_in_code_are_the_cell_constants():
    from nerfdyn_planner.planner_node import PARAMETERS
    from nerfdyn_planner.rrt import RRTConfig
    from nerfdyn_planner.safety import EnvelopeConfig

    env, rrt = EnvelopeConfig(), RRTConfig()
    assert (env.workspace_min, env.workspace_max, env.push_height, env.max_step) == (
        *cell.WORKSPACE_XY, cell.PUSH_HEIGHT, cell.MAX_STEP)
    assert (rrt.workspace_min, rrt.workspace_max, rrt.step) == (*cell.WORKSPACE_XY, cell.MAX_STEP)
    assert PARAMETERS['max_step'][0] == cell.PLANNER_MAX_STEP and PARAMETERS['push_height'][0] == cell.PUSH_HEIGHT
    # the model's grid (another module's default) spans the same box
    from nerfdyn_model.config import AutoencoderConfig

    cfg = AutoencoderConfig()
    assert (tuple(cfg.workspace_min), tuple(cfg.workspace_max)) == (cell.WORKSPACE_MIN, cell.WORKSPACE_MAX)
