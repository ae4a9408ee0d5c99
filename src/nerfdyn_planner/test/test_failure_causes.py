"""benchmarks/planner/failure_causes.py on hand-made traces: border boxes, who pushed them, empty plans."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[3] / 'benchmarks' / 'planner' / 'failure_causes.py'


def _load():
    spec = importlib.util.spec_from_file_location('failure_causes', SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _step(status, reason, pusher, centers):
    return {'status': status, 'reason': reason, 'pusher': pusher, 'true_centers': centers}


def _task(trace, success=False, end='no_plan'):
    goals = {'red': {'xmin': -0.15, 'ymin': -0.05, 'xmax': -0.07, 'ymax': 0.05},
             'blue': {'xmin': 0.0, 'ymin': 0.0, 'xmax': 0.08, 'ymax': 0.08}}
    return {'config': 'full', 'objects': 2, 'seed': 7, 'success': success, 'end': end, 'reason': 'r',
            'boxes_placed': 0, 'pushes': len(trace), 'replans': 3, 'trace': trace, 'goals': goals}


def test_a_box_shoved_to_the_border_by_its_neighbour_is_a_chain_and_the_empty_plans_are_counted(tmp_path):
    fc = _load()
    trace = [_step('replanned', None, [0.05, -0.1], {'red': [0.1, -0.1], 'blue': [0.14, -0.1]}),
             _step('executing', None, [0.07, -0.1], {'red': [0.12, -0.1], 'blue': [0.158, -0.1]}),
             _step('executing', None, [0.09, -0.1], {'red': [0.135, -0.1], 'blue': [0.165, -0.1]}),
             _step('no_plan', fc.EMPTY_PLAN, [0.09, -0.1], {'red': [0.135, -0.1], 'blue': [0.165, -0.1]}),
             _step('no_plan', fc.EMPTY_PLAN, [0.09, -0.1], {'red': [0.135, -0.1], 'blue': [0.165, -0.1]})]
    solved = _task(trace[:1], success=True)
    run = tmp_path / 'plan_benchmark.json'
    run.write_text(json.dumps({'tasks': [_task(trace), solved]}))
    assert fc.main([str(run), '--out', str(tmp_path / 'causes')]) == 0
    out = json.loads((tmp_path / 'causes.json').read_text())
    assert out['border_margin_m'] == 0.04 and len(out['tasks']) == 1      # the solved task is not read
    reading = out['tasks'][0]
    assert reading['empty_plans'] == 2 and reading['first_empty_plan_step'] == 3
    # blue crossed x = 0.16 at step 2, with the pusher touching red (the nearer box): a chain; red, still
    # inside the margin and outside its region, is not a border box
    assert reading['border_boxes'] == [{'box': 'blue', 'crossed_at_step': 2, 'pushed_by': 'chain (red)',
                                        'true_center': [0.165, -0.1]}]
    assert fc.cause(reading) == 'border'
    assert '| full | 2 | border | 1 |' in (tmp_path / 'causes.md').read_text()


def test_a_box_pushed_out_by_the_pusher_itself_and_a_box_inside_its_region_at_the_border():
    fc = _load()
    lo, hi = fc._inner(((-0.2, -0.2), (0.2, 0.2)), 0.04)
    trace = [_step('replanned', None, [-0.1, 0.1], {'red': [-0.14, 0.1], 'blue': [0.05, 0.05]}),
             _step('executing', None, [-0.12, 0.1], {'red': [-0.165, 0.1], 'blue': [0.05, 0.05]})]
    reading = fc.read_task(_task(trace, end='push_budget'), lo, hi)
    assert [b['pushed_by'] for b in reading['border_boxes']] == ['pusher']
    task = _task(trace, end='push_budget')
    task['goals']['red'] = {'xmin': -0.18, 'ymin': 0.05, 'xmax': -0.1, 'ymax': 0.13}   # reaches past the margin
    inside = fc.read_task(task, lo, hi)
    assert inside['border_boxes'] == [] and fc.cause(inside) == 'push_budget'


def test_knock_outs_are_the_steps_a_placed_box_leaves_its_region(tmp_path):
    """Blue rests in its region; the pusher pushes red into it and it leaves (a chain), comes back (not a
    knock-out), then leaves again with no box near the pusher (slid)."""
    fc = _load()
    trace = [_step('replanned', None, [-0.1, 0.04], {'red': [-0.05, 0.04], 'blue': [0.01, 0.04]}),
             _step('executing', None, [-0.08, 0.04], {'red': [-0.03, 0.04], 'blue': [-0.01, 0.04]}),
             _step('executing', None, [-0.05, 0.04], {'red': [-0.03, 0.1], 'blue': [-0.01, 0.04]}),
             _step('executing', None, [-0.15, -0.15], {'red': [-0.03, 0.1], 'blue': [0.01, 0.04]}),
             _step('executing', None, [-0.15, -0.15], {'red': [-0.03, 0.1], 'blue': [0.09, 0.04]})]
    task = _task(trace, end='push_budget')
    regions = {k: fc.GoalRegion(k, **v) for k, v in task['goals'].items()}
    assert fc.knock_outs(trace, regions) == [{'box': 'blue', 'step': 1, 'pushed_by': 'chain (red)'},
                                             {'box': 'blue', 'step': 4, 'pushed_by': 'slid'}]
    run = tmp_path / 'plan_benchmark.json'
    run.write_text(json.dumps({'tasks': [task]}))
    assert fc.main([str(run), '--out', str(tmp_path / 'causes')]) == 0
    md = (tmp_path / 'causes.md').read_text()
    assert '| 0 / 1 / 1 |' in md and '| full | 2 | chain | 1 |' in md and '| full | 2 | slid | 1 |' in md
