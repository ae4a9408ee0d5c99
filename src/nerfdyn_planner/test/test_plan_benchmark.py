"""plan_benchmark end to end on tiny budgets: one closed-loop task with the shipped models, then --merge."""

from __future__ import annotations

import json

import pytest
import torch

from nerfdyn_model.checkpoint import default_dynamics_checkpoint
from nerfdyn_planner import plan_benchmark


@pytest.fixture
def keep_torch_threads():
    n = torch.get_num_threads()            # plan_benchmark sets --threads for the process
    yield
    torch.set_num_threads(n)


def test_one_task_writes_json_and_table_and_merge_combines_runs(tmp_path, keep_torch_threads):
    runs = []
    for config in ('full', 'control_tree'):
        out = tmp_path / config
        argv = ['--objects', '1', '--tasks', '1', '--first-seed', '3', '--configs', config, '--max-samples', '48',
                '--max-seconds', '2', '--max-pushes', '2', '--pushes-per-box', '3', '--max-cycles', '4',
                '--max-replans', '2', '--steer', '0.5', '--trace', '--quiet', '--out', str(out)]
        if config == 'full':                        # models named on the command line reach the merged table
            argv += ['--dynamics-full', str(default_dynamics_checkpoint())]
        assert plan_benchmark.main(argv) == 0
        result = json.loads((out / 'plan_benchmark.json').read_text())
        task = result['tasks'][0]
        assert task['config'] == config and task['objects'] == 1 and task['seed'] == 3
        assert task['budget'] == {'pushes': 3, 'plans': 2, 'seconds': None}    # 3 per box, 1 box, above the 2
        assert task['boxes_placed'] == int(task['success'])                  # one box: placed iff solved
        assert 0 <= task['pushes'] <= 3 and task['end'] in ('done', 'push_budget', 'no_plan', 'timeout',
                                                              'object_left_workspace')
        summary = result['summary'][config]['1']
        assert summary['mean_boxes_placed'] == task['boxes_placed']
        for key in ('success_rate', 'median_tree_size', 'median_planning_seconds', 'expansions_per_second'):
            assert key in summary
        assert summary['expansions_per_second'] > 0
        # a cycle that planned records its plan (a search of 48 nodes may find no action the first time)
        planned = [c for c in task['trace'] if c['status'] == 'replanned']
        assert planned and all('plan_com_path' in c for c in planned), task['trace']
        # the plans that found nothing are counted, every one a cycle whose reason says so
        from nerfdyn_planner.mpc import NO_ACTION_FOUND
        assert task['empty_plans'] == sum(c['reason'] == NO_ACTION_FOUND for c in task['trace']) <= task['replans']
        assert summary['empty_plan_share'] == task['empty_plans'] / max(task['replans'], 1)
        assert summary['solved_at_a_budget'] == int(task['success'] and task['end'] != 'done')
        assert result['args']['steer'] == 0.5
        # the weights that ran, by digest: the shipped pair here
        from nerfdyn_model.checkpoint import default_checkpoint, load_checkpoint, weights_digest
        assert result['weights_sha256']['autoencoder'] == weights_digest(load_checkpoint(default_checkpoint())[0])
        assert set(result['weights_sha256']) == {'autoencoder', 'dynamics_full'}
        runs.append(str(out))
    merged = tmp_path / 'merged'
    assert plan_benchmark.main(['--merge', *runs, '--out', str(merged)]) == 0
    table = (merged / 'plan_benchmark.md').read_text()
    assert '| full | 1 | 1 |' in table and '| control_tree | 1 | 1 |' in table and ' of 1 |' in table
    assert '--first-seed 3' in table and '--steer 0.5' in table and '--pushes-per-box 3' in table
    assert f'--dynamics-full {default_dynamics_checkpoint()}' in table
    assert 'at most 3 pushes per box (at least 2), 2 plans' in table
    again = tmp_path / 'again'                      # a merged report merges on, run by run
    assert plan_benchmark.main(['--merge', str(merged), runs[0], '--out', str(again)]) == 0
    result = json.loads((again / 'plan_benchmark.json').read_text())
    assert len(result['runs']) == 3 and len(result['tasks']) == 3 and result['merged_from'] == [*runs, runs[0]]
    assert all('weights_sha256' in run for run in result['runs'])


def test_planner_options_reach_their_configs():
    """Every option flag names a field of the config it goes to (a wrong name would be a TypeError)."""
    from nerfdyn_planner.mpc import MPCConfig
    from nerfdyn_planner.rrt import RRTConfig

    args = plan_benchmark.build_parser().parse_args(
        ['--tracking-pusher-weight', '0.2', '--action-noise', '0.3', '--replan-threshold', '0.03',
         '--contact-tolerance', '0.01', '--no-shortcut', '--plans-per-box', '4', '--max-failed-executions', '10',
         '--task-seconds-per-box', '60', '--box-order', 'nearest_first', '--border-slack', '0.01', '--push-detour',
         '--chain-guard', '--placed-guard', '--inference-dilation', '1', '--pushed-only', '--border-replan', '0.005',
         '--adjacency', 'once', '--still-distance', '0.001', '--dilate-moved-only'])
    mpc = MPCConfig(**plan_benchmark._given(args, *plan_benchmark.MPC_OPTIONS))
    rrt = RRTConfig(**plan_benchmark._given(args, *plan_benchmark.RRT_OPTIONS))
    assert (mpc.pusher_weight, mpc.action_noise, mpc.replan_threshold, mpc.border_replan) == (0.2, 0.3, 0.03, 0.005)
    assert (rrt.contact_tolerance, rrt.shortcut, rrt.pusher_weight) == (0.01, False, RRTConfig().pusher_weight)
    assert rrt.border_slack == 0.01 and rrt.push_detour and rrt.chain_guard and rrt.placed_guard
    assert plan_benchmark._given(args, *plan_benchmark.SESSION_OPTIONS) == {'box_order': 'nearest_first'}
    # the command line a merged table prints for a run parses back to the same options
    again = plan_benchmark.build_parser().parse_args(plan_benchmark._argv_of(vars(args)))
    assert vars(again) == vars(args)


def test_merge_keeps_only_the_failed_tasks_traces_without_planned_paths(tmp_path):
    """``--keep-traces failed``: a solved task loses its trace, a failed one keeps every cycle but not the
    planned paths; the default keeps everything."""
    cycle = {'status': 'replanned', 'model_centers': {'blue': [0.0, 0.1]}, 'plan_com_path': [[[0.0, 0.1]]]}
    committed = json.loads((plan_benchmark.DEFAULT_OUT / 'plan_benchmark.json').read_text())['tasks']
    solved = next(t for t in committed if t['success'])
    unsolved = next(t for t in committed if not t['success'])
    tasks = [{**t, 'trace': [cycle, {'status': 'tracking'}]} for t in (solved, unsolved)]
    run = tmp_path / 'run'
    run.mkdir()
    args = vars(plan_benchmark.build_parser().parse_args(['--objects', '1', '--tasks', '2']))
    (run / 'plan_benchmark.json').write_text(json.dumps({'args': args, 'seconds': 1.0, 'machine': {},
                                                         'dynamics': {}, 'tasks': tasks}))
    for keep, out in (('all', tmp_path / 'all'), ('failed', tmp_path / 'failed')):
        assert plan_benchmark.main(['--merge', str(run), '--keep-traces', keep, '--out', str(out)]) == 0
    every = json.loads((tmp_path / 'all' / 'plan_benchmark.json').read_text())['tasks']
    failed = json.loads((tmp_path / 'failed' / 'plan_benchmark.json').read_text())['tasks']
    assert every == tasks
    assert 'trace' not in failed[0] and failed[1]['trace'] == [{k: v for k, v in cycle.items()
                                                                if k != 'plan_com_path'}, {'status': 'tracking'}]
    assert json.loads((run / 'plan_benchmark.json').read_text())['tasks'] == tasks       # the run is untouched


def test_dynamics_switches_reach_the_full_model_only(tmp_path, monkeypatch, capsys, keep_torch_threads):
    from nerfdyn_model.checkpoint import CheckpointError
    from nerfdyn_model.world_model import WorldModel

    base = ['--objects', '1', '--tasks', '1', '--configs', 'full', 'dense', '--quiet', '--out', str(tmp_path)]
    assert plan_benchmark.main([*base, '--inference-dilation', '-1']) == 2
    assert '--inference-dilation must be >= 0' in capsys.readouterr().err
    loads = {}

    def load(autoencoder=None, dynamics=None, variant='full', **kwargs):
        loads[variant] = kwargs
        if len(loads) == 2:
            raise CheckpointError('stop here')     # both loads seen: no search needed
        return None

    monkeypatch.setattr(WorldModel, 'load', staticmethod(load))
    assert plan_benchmark.main([*base, '--inference-dilation', '1', '--pushed-only', '--dilate-pusher-only',
                                '--adjacency', 'once', '--still-distance', '0.001', '--no-dilate-moved-only']) == 2
    assert loads['full'] == {'bf16': False, 'inference_dilation': 1, 'pushed_only': True, 'dilate_pusher_only': True,
                             'dilate_moved_only': False, 'adjacency': 'once', 'still_distance': 0.001}
    assert not {'inference_dilation', 'pushed_only', 'dilate_pusher_only', 'dilate_moved_only', 'adjacency',
                'still_distance'} & set(loads['dense'])
    loads.clear()
    assert plan_benchmark.main(base) == 2                          # neither given: the checkpoint's own rule
    assert 'pushed_only' not in loads['full'] and 'inference_dilation' not in loads['full']
