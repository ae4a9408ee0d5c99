"""Box-sorting tasks: goal regions, the sparse cost, YAML files, random solvable tasks, sim scenes."""

from __future__ import annotations

import importlib.resources
import math
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from nerfdyn_planner.tasks import (
    DEFAULT_WORKSPACE,
    PUSH_CLEARANCE,
    PUSHER_RADIUS,
    GoalRegion,
    Task,
    TaskError,
    initial_from_scene,
    load_task,
    push_geometry,
    random_task,
    save_task,
    solvability_problems,
)

PACKAGE = Path(__file__).resolve().parents[1]
EXAMPLE = PACKAGE / 'config' / 'tasks' / 'two_box_sorting.yaml'
BIN = GoalRegion('blue', -0.1, 0.0, 0.0, 0.05)


def two_box_initial(**blue) -> dict:
    return {'objects': [{'name': 'blue', 'size': [0.06, 0.04], 'xy': [0.1, -0.1], 'yaw': 0.0, **blue},
                        {'name': 'yellow', 'size': [0.05, 0.05], 'xy': [-0.1, -0.1], 'yaw': 0.5}],
            'pusher': {'xy': [0.0, -0.17]}}


def two_box_task(**blue) -> Task:
    return Task({'blue': GoalRegion('blue', -0.15, 0.08, -0.06, 0.17),
                 'yellow': GoalRegion('yellow', 0.06, 0.08, 0.15, 0.17)}, two_box_initial(**blue))


# ---------------------------------------------------------------------------------------------- regions
@pytest.mark.parametrize('xy, inside', [
    ((-0.05, 0.02), True), ((-0.1, 0.0), True), ((0.0, 0.05), True), ((-0.1, 0.05), True), ((0.0, 0.025), True),
    ((0.0001, 0.02), False), ((-0.05, -0.0001), False), ((-0.05, 0.0501), False), ((0.5, 0.5), False),
    ((math.nan, 0.02), False), ((-0.05, math.inf), False), ((-0.05, 0.02, 7.0), True),
])
def test_contains_one_point(xy, inside):
    assert BIN.contains(xy) is inside


def test_contains_and_distance_are_vectorized():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.2, 0.2, size=(500, 2))
    pts[:5] = [[-0.1, 0.0], [0.0, 0.05], [math.nan, 0.0], [-0.05, 0.025], [0.1, 0.1]]
    inside = BIN.contains(pts)
    dist = BIN.distance(pts)
    assert inside.shape == (500,) and inside.dtype == bool and dist.shape == (500,)
    assert inside.any() and not inside.all()
    for p, a, d in zip(pts, inside, dist, strict=True):
        assert BIN.contains(p) == a
        assert BIN.distance(p) == d or (math.isnan(d) and math.isnan(BIN.distance(p)))
    finite = ~np.isnan(dist)
    np.testing.assert_array_equal(inside[finite], dist[finite] == 0.0)
    grid = pts[:12].reshape(3, 4, 2)                       # any leading shape
    assert BIN.contains(grid).shape == (3, 4) and BIN.distance(grid).shape == (3, 4)
    xyz = np.concatenate([pts, np.ones((500, 1))], axis=1)   # (N, 3): z ignored
    np.testing.assert_array_equal(BIN.contains(xyz), inside)


@pytest.mark.parametrize('xy, d', [
    ((-0.05, 0.02), 0.0), ((-0.1, 0.05), 0.0),                       # inside, on a corner
    ((0.03, 0.02), 0.03), ((-0.05, -0.04), 0.04), ((-0.13, 0.02), 0.03), ((-0.05, 0.07), 0.02),   # beside a side
    ((0.03, 0.09), 0.05), ((-0.13, -0.04), 0.05),                    # beyond a corner: Euclidean (3-4-5)
])
def test_distance(xy, d):
    assert BIN.distance(xy) == pytest.approx(d, abs=1e-12)
    assert isinstance(BIN.distance(xy), float)


def test_distance_of_nan_is_nan():
    assert math.isnan(BIN.distance((math.nan, 0.0)))


def test_region_properties():
    np.testing.assert_allclose(BIN.center, [-0.05, 0.025])
    np.testing.assert_allclose(BIN.size, [0.1, 0.05])
    assert BIN.overlaps(GoalRegion('x', -0.02, 0.04, 0.1, 0.1))
    assert BIN.overlaps(GoalRegion('x', 0.0, 0.0, 0.1, 0.1))                  # touching counts
    assert not BIN.overlaps(GoalRegion('x', 0.001, 0.0, 0.1, 0.1))
    assert BIN.overlaps(GoalRegion('x', 0.005, 0.0, 0.1, 0.1), gap=0.01)
    assert BIN.inside(*DEFAULT_WORKSPACE) and not BIN.inside(*DEFAULT_WORKSPACE, margin=0.11)


@pytest.mark.parametrize('points', [0.0, [0.0], [[0.0, 0.0, 0.0, 0.0]]])
def test_points_need_two_or_three_coordinates(points):
    with pytest.raises(ValueError, match='shaped'):
        BIN.contains(points)


@pytest.mark.parametrize('args, match', [
    (('b', 0.1, 0.0, 0.1, 0.1), r'xmin \(0.1\) must be < xmax'),
    (('b', 0.2, 0.0, 0.1, 0.1), 'xmin'),
    (('b', 0.0, 0.1, 0.1, 0.0), r'ymin \(0.1\) must be < ymax'),
    (('b', math.nan, 0.0, 0.1, 0.1), 'xmin must be finite'),
    (('b', 0.0, 0.0, math.inf, 0.1), 'xmax must be finite'),
    (('b', 0.0, 0.0, 0.1, '0.2'), 'ymax must be a number'),
    (('b', 0.0, True, 0.1, 0.2), 'ymin must be a number'),
    (('', 0.0, 0.0, 0.1, 0.1), 'non-empty string'),
])
def test_region_errors(args, match):
    with pytest.raises(TaskError, match=match):
        GoalRegion(*args)


def test_task_error_is_a_value_error():
    assert issubclass(TaskError, ValueError)


# ---------------------------------------------------------------------------------------------- cost
def test_cost_counts_objects_outside_their_region():
    task = two_box_task()
    in_blue, in_yellow = task.goals['blue'].center, task.goals['yellow'].center
    assert task.cost({'blue': in_blue, 'yellow': in_yellow}) == 0
    assert task.solved({'blue': in_blue, 'yellow': in_yellow})
    assert task.cost({'blue': in_yellow, 'yellow': in_blue}) == 2      # swapped: both wrong
    assert task.cost({'blue': in_blue, 'yellow': (0.0, 0.0)}) == 1
    assert not task.solved({'blue': in_blue, 'yellow': (0.0, 0.0)})
    assert task.cost({'blue': [*in_blue, 0.025], 'yellow': [*in_yellow, 0.025]}) == 0   # (3,) centers
    assert task.cost({'blue': in_blue}) == 1                            # undetected object: outside
    assert task.cost({'blue': (math.nan, 0.1), 'yellow': in_yellow}) == 1
    assert task.cost({'blue': in_blue, 'yellow': in_yellow, 'lime': (0.0, 0.0)}) == 0   # no goal, no cost
    assert task.cost(task.initial_centers()) == 2
    assert isinstance(task.cost({}), int) and task.cost({}) == 2
    with pytest.raises(ValueError, match='costs'):
        task.cost({'blue': np.zeros((4, 2)), 'yellow': in_yellow})


def test_batched_costs_equal_single_costs():
    task = two_box_task()
    rng = np.random.default_rng(3)
    centers = {'blue': rng.uniform(-0.2, 0.2, size=(200, 2)), 'yellow': rng.uniform(-0.2, 0.2, size=(200, 3))}
    centers['blue'][:50] = task.goals['blue'].center + rng.uniform(-0.04, 0.04, size=(50, 2))
    centers['yellow'][:30, :2] = task.goals['yellow'].center
    batch = task.costs(centers)
    assert batch.shape == (200,) and batch.dtype == np.int64
    expected = [task.cost({k: v[b] for k, v in centers.items()}) for b in range(200)]
    np.testing.assert_array_equal(batch, expected)
    assert set(batch.tolist()) == {0, 1, 2}
    only_blue = task.costs({'blue': centers['blue']})
    np.testing.assert_array_equal(only_blue, [task.cost({'blue': c}) for c in centers['blue']])
    with pytest.raises(ValueError, match='batch size'):
        task.costs({'blue': np.zeros((3, 2)), 'yellow': np.zeros((4, 2))})


# ---------------------------------------------------------------------------------------------- tasks and YAML
def test_example_task_file():
    task = load_task(EXAMPLE)
    assert task.name == 'two_box_sorting' and task.object_names == ['blue', 'yellow']
    assert task.workspace == DEFAULT_WORKSPACE
    assert solvability_problems(task, min_goal_distance=0.06) == []
    assert task.cost(task.initial_centers()) == 2
    table = yaml.safe_load((importlib.resources.files('nerfdyn_perception') / 'data' / 'object_table.yaml').read_text())
    objects = {o['name'] for o in table['objects'] if o['role'] == 'object'}
    assert set(task.object_names) <= objects


@pytest.mark.parametrize('path', sorted((PACKAGE / 'config' / 'tasks').glob('*.yaml')), ids=lambda p: p.stem)
def test_every_packaged_task_is_solvable_by_straight_pushes(path):
    task = load_task(path)
    assert task.name == path.stem
    assert solvability_problems(task, min_goal_distance=0.06) == []
    assert task.cost(task.initial_centers()) == len(task.goals), 'every box starts outside its region'
    table = yaml.safe_load((importlib.resources.files('nerfdyn_perception') / 'data' / 'object_table.yaml').read_text())
    assert set(task.object_names) <= {o['name'] for o in table['objects'] if o['role'] == 'object'}


def test_setup_installs_the_task_files(monkeypatch):
    import setuptools

    captured = {}
    monkeypatch.setattr(setuptools, 'setup', lambda **kw: captured.update(kw))
    monkeypatch.chdir(PACKAGE)
    runpy.run_path(str(PACKAGE / 'setup.py'))
    data = dict(captured['data_files'])
    installed = data['share/nerfdyn_planner/config/tasks']
    assert {'config/tasks/two_box_sorting.yaml', 'config/tasks/four_box_sorting.yaml'} <= set(installed)


@pytest.mark.parametrize('make', [
    lambda: load_task(EXAMPLE),
    lambda: Task({'blue': BIN}),
    lambda: Task({'blue': BIN}, name='no scene', workspace=((-0.3, -0.25), (0.3, 0.25))),
    lambda: random_task(1, 4),
    lambda: random_task(6, 11),
])
def test_yaml_round_trip(tmp_path, make):
    task = make()
    path = tmp_path / 'task.yaml'
    save_task(task, path)
    again = load_task(path)
    assert again == task
    assert again.to_dict() == task.to_dict()
    assert path.read_text().startswith('#')


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    return path


GOALS = 'goals:\n  blue: {xmin: -0.1, ymin: 0.0, xmax: 0.0, ymax: 0.05}\n'
INITIAL = ('initial:\n  objects:\n    - {name: blue, size: [0.05, 0.04], xy: [0.1, -0.1], yaw: 0.0}\n'
           '  pusher: {xy: [0.0, -0.15]}\n')


@pytest.mark.parametrize('text, match', [
    ('', 'must be a mapping'),
    ('- 1\n- 2\n', 'must be a mapping'),
    ('goals: [\n', 'not valid YAML'),
    ('name: x\n', "no 'goals'"),
    ('goals: {}\n', 'non-empty mapping'),
    ('goals: [1, 2]\n', 'non-empty mapping'),
    (GOALS + 'colour: red\n', r"unknown key\(s\) \['colour'\]"),
    ('goals:\n  blue: {xmin: -0.1, ymin: 0.0, xmax: 0.0, ymax: 0.05, zmax: 1}\n',
     r"goal 'blue': unknown key\(s\) \['zmax'\]"),
    ('goals:\n  blue: {xmin: -0.1, ymin: 0.0, xmax: 0.0}\n', r"goal 'blue' lacks \['ymax'\]"),
    ('goals:\n  blue: [0, 0, 1, 1]\n', "goal 'blue' must be a mapping"),
    ('goals:\n  blue: {xmin: 0.1, ymin: 0.0, xmax: 0.0, ymax: 0.05}\n', r'xmin \(0.1\) must be < xmax \(0.0\)'),
    ('goals:\n  blue: {xmin: 0.0, ymin: 0.0, xmax: 0.0, ymax: 0.05}\n', 'must be < xmax'),
    ('goals:\n  blue: {xmin: -0.1, ymin: 0.06, xmax: 0.0, ymax: 0.05}\n', 'ymin'),
    ('goals:\n  blue: {xmin: .nan, ymin: 0.0, xmax: 0.0, ymax: 0.05}\n', 'xmin must be finite'),
    ('goals:\n  blue: {xmin: -0.1, ymin: 0.0, xmax: .inf, ymax: 0.05}\n', 'xmax must be finite'),
    ('goals:\n  blue: {xmin: -0.1, ymin: 0.0, xmax: zero, ymax: 0.05}\n', 'xmax must be a number'),
    ('goals:\n  blue: {xmin: -0.1, ymin: 0.0, xmax: 0.25, ymax: 0.05}\n', 'not inside the workspace'),
    ('goals:\n  blue: {xmin: -0.3, ymin: -0.3, xmax: -0.25, ymax: -0.25}\n', 'not inside the workspace'),
    (GOALS + 'workspace: {min: [-0.2, -0.2], max: [-0.02, 0.2]}\n', 'not inside the workspace'),
    (GOALS + 'workspace: {min: [0.2, -0.2], max: [-0.2, 0.2]}\n', 'below max'),
    (GOALS + 'workspace: {min: [-0.2, .nan], max: [0.2, 0.2]}\n', 'finite'),
    (GOALS + 'workspace: [-0.2, 0.2]\n', "'workspace' must be"),
    (GOALS + 'workspace: {min: [-0.2], max: [0.2, 0.2]}\n', 'must be a pair'),
    (GOALS + 'name: [1]\n', "'name' must be a string"),
    (GOALS + 'initial: [1]\n', "'initial' must be a mapping"),
    (GOALS + 'initial:\n  objects: []\n', "needs both 'objects' and 'pusher'"),
    (GOALS + 'initial:\n  objects: []\n  pusher: {xy: [0, 0]}\n  camera: 1\n', r"unknown key\(s\) \['camera'\]"),
    (GOALS + 'initial:\n  objects: []\n  pusher: {xy: [0, 0]}\n', r"lacks the object\(s\) of goal\(s\) \['blue'\]"),
    (GOALS + INITIAL.replace('yaw: 0.0', 'yaw: 0.0, mass: 1'), r"unknown key\(s\) \['mass'\]"),
    (GOALS + INITIAL.replace(', yaw: 0.0', ''), r"lacks \['yaw'\]"),
    (GOALS + INITIAL.replace('yaw: 0.0', 'yaw: .nan'), "'blue' yaw must be finite"),
    (GOALS + INITIAL.replace('xy: [0.1, -0.1]', 'xy: [0.1, .inf]'), r"xy\[1\] must be finite"),
    (GOALS + INITIAL.replace('xy: [0.1, -0.1]', 'xy: [0.3, -0.1]'), 'outside the workspace'),
    (GOALS + INITIAL.replace('size: [0.05, 0.04]', 'size: [0.05, -0.04]'), 'must be positive'),
    (GOALS + INITIAL.replace('size: [0.05, 0.04]', 'size: [0.05, 0.04, 0.05]'), 'size must be a pair'),
    (GOALS + INITIAL.replace('name: blue', 'name: 7'), 'non-empty string'),
    (GOALS + INITIAL.replace('pusher: {xy: [0.0, -0.15]}', 'pusher: {xy: [0.0, -0.25]}'), 'pusher'),
    (GOALS + INITIAL.replace('pusher: {xy: [0.0, -0.15]}', 'pusher: {}'), "lacks 'xy'"),
    (GOALS + INITIAL.replace('pusher: {xy: [0.0, -0.15]}', 'pusher: {xy: [0, 0], yaw: 1}'), 'unknown key'),
    (GOALS + INITIAL.replace('pusher: {xy: [0.0, -0.15]}', 'pusher: [0, 0]'), "'initial.pusher' must be"),
    (GOALS + INITIAL.replace('objects:\n', 'objects:\n    - {name: blue, size: [0.05, 0.04], xy: [0, 0.1], yaw: 0}\n'),
     'duplicate names'),
    (GOALS + INITIAL.replace('objects:\n', 'objects:\n    - 3\n'), 'must be a mapping'),
])
def test_task_file_errors(tmp_path, text, match):
    path = _write(tmp_path, text)
    with pytest.raises(TaskError, match=match) as info:
        load_task(path)
    assert str(path) in str(info.value), 'the message names the file'


def test_a_valid_hand_written_file_loads(tmp_path):
    task = load_task(_write(tmp_path, GOALS + INITIAL))
    assert task.initial['objects'][0]['size'] == (0.05, 0.04) and task.initial['pusher']['xy'] == (0.0, -0.15)


def test_missing_task_file(tmp_path):
    with pytest.raises(TaskError, match=r'task file not found: .*nowhere\.yaml'):
        load_task(tmp_path / 'nowhere.yaml')
    with pytest.raises(TaskError, match='cannot read'):
        load_task(tmp_path)                                   # a directory


def test_task_constructor_errors():
    with pytest.raises(TaskError, match='at least one goal'):
        Task({})
    with pytest.raises(TaskError, match='holds a region named'):
        Task({'yellow': BIN})
    with pytest.raises(TaskError, match='must be a GoalRegion'):
        Task({'blue': (0, 0, 1, 1)})
    with pytest.raises(TaskError, match='workspace'):
        Task({'blue': BIN}, workspace=(0.2, 0.2))
    with pytest.raises(TaskError, match=r"lacks the object\(s\) of goal\(s\) \['yellow'\]"):
        Task({'blue': BIN, 'yellow': GoalRegion('yellow', 0.1, 0.1, 0.15, 0.15)},
             {'objects': two_box_initial()['objects'][:1], 'pusher': {'xy': (0, 0)}})


def test_initial_is_normalized_and_extra_objects_are_distractors():
    task = Task({'blue': GoalRegion('blue', -0.15, 0.08, -0.06, 0.17)}, two_box_initial())
    o = task.initial['objects'][0]
    assert o == {'name': 'blue', 'size': (0.06, 0.04), 'xy': (0.1, -0.1), 'yaw': 0.0}
    assert all(isinstance(v, float) for v in (*o['size'], *o['xy'], o['yaw']))
    assert set(task.initial_centers()) == {'blue', 'yellow'}
    assert task.object_names == ['blue']
    assert Task({'blue': BIN}).initial_centers() == {}


# ---------------------------------------------------------------------------------------------- solvability
def test_push_geometry():
    region = GoalRegion('blue', 0.05, -0.05, 0.15, 0.05)           # center (0.1, 0)
    geo = push_geometry((-0.1, 0.0), region, object_radius=0.03)
    np.testing.assert_allclose(geo['direction'], [1.0, 0.0])
    np.testing.assert_allclose(geo['approach'], [-0.1 - 0.03 - PUSHER_RADIUS - PUSH_CLEARANCE, 0.0])
    np.testing.assert_allclose(geo['push_end'], [0.1 - 0.03 - PUSHER_RADIUS - PUSH_CLEARANCE, 0.0])
    np.testing.assert_allclose(geo['goal'], [0.1, 0.0])


def test_solvability_problems_are_found():
    assert solvability_problems(two_box_task(), min_goal_distance=0.06) == []
    assert solvability_problems(Task({'blue': BIN})) == ['no initial scene']
    # A plain straight push with room on both ends.
    fine = Task({'blue': GoalRegion('blue', -0.04, 0.1, 0.04, 0.18)},
                 {'objects': [{'name': 'blue', 'size': (0.04, 0.04), 'xy': (0.0, 0.05), 'yaw': 0.0}],
                  'pusher': {'xy': (0.1, 0.1)}})
    assert solvability_problems(fine) == []
    # Blue hugs the back edge and its bin lies in front: no room for the pusher behind it.
    behind = Task({'blue': GoalRegion('blue', -0.04, -0.18, 0.04, -0.1)},
                  {'objects': [{'name': 'blue', 'size': (0.06, 0.06), 'xy': (0.0, 0.17), 'yaw': 0.0}],
                   'pusher': {'xy': (0.1, 0.1)}})
    assert any('approach point' in p for p in solvability_problems(behind))
    # The bin hugs the edge: the box does not fit in the workspace at the bin's center.
    edge = Task({'blue': GoalRegion('blue', 0.17, -0.02, 0.2, 0.02)},
                {'objects': [{'name': 'blue', 'size': (0.06, 0.06), 'xy': (-0.1, 0.0), 'yaw': 0.0}],
                 'pusher': {'xy': (0.1, 0.1)}})
    assert any('does not fit' in p for p in solvability_problems(edge))
    # Already in its region, or too close to it.
    assert any('starts 0.000 m' in p for p in solvability_problems(two_box_task(xy=[-0.1, 0.1])))
    near = two_box_task(xy=[-0.1, 0.05])
    assert solvability_problems(near) == []
    assert any('starts 0.030 m' in p for p in solvability_problems(near, min_goal_distance=0.06))
    # Yellow starts where blue has to go.
    blocked = two_box_task()
    blocked.initial['objects'][1]['xy'] = tuple(blocked.goals['blue'].center + [0.03, 0.0])
    assert any('would touch yellow where yellow starts' in p for p in solvability_problems(blocked))


def _footprint_radius(size) -> float:
    return float(np.hypot(size[0], size[1])) / 2


def _assert_good_random_task(task: Task, n: int) -> None:
    """The properties random_task promises, checked independently of its sampler."""
    from nerfdyn_sim.palette import OBJECT_COLOR_NAMES

    lo, hi = (np.array(w) for w in task.workspace)
    objs = task.initial['objects']
    assert len(objs) == n and task.object_names == [o['name'] for o in objs]
    assert set(task.object_names) <= set(OBJECT_COLOR_NAMES)
    regions = list(task.goals.values())
    for r in regions:
        assert r.size.min() >= 0.08 - 1e-12 and r.size.max() <= 0.1 + 1e-12
        assert r.inside(lo, hi, margin=0.02)
    for i, a in enumerate(regions):
        for b in regions[i + 1:]:
            assert not a.overlaps(b, gap=0.01), (a, b)
    discs = [(np.array(o['xy']), _footprint_radius(o['size'])) for o in objs]
    for o, (c, r) in zip(objs, discs, strict=True):
        assert 0.03 <= min(o['size']) <= max(o['size']) <= 0.08
        assert np.all(c - r >= lo) and np.all(c + r <= hi)          # footprint inside the workspace
        assert task.goals[o['name']].distance(c) >= 0.06            # starts >= 6 cm from its region
        assert not any(g.contains(c) for g in regions)              # and in no region at all
    for i in range(n):
        for j in range(i + 1, n):                                   # boxes do not overlap
            assert np.hypot(*(discs[i][0] - discs[j][0])) > discs[i][1] + discs[j][1]
    pusher = np.array(task.initial['pusher']['xy'])
    for c, r in discs:                                              # the pusher starts clear of every box
        assert np.hypot(*(pusher - c)) > r + PUSHER_RADIUS
    # Solvable by straight pushes: the pusher's approach point behind each box and its end point
    # lie in the workspace (recomputed here, not taken from push_geometry).
    for o, (c, r) in zip(objs, discs, strict=True):
        g = task.goals[o['name']].center
        u = (g - c) / np.linalg.norm(g - c)
        for p in (c - u * (r + 0.02), g - u * (r + 0.02)):
            assert np.all(p >= lo + PUSHER_RADIUS - 1e-12) and np.all(p <= hi - PUSHER_RADIUS + 1e-12)
        assert np.all(g - r >= lo) and np.all(g + r <= hi)
    assert solvability_problems(task, min_goal_distance=0.06) == []
    assert task.cost(task.initial_centers()) == n


@pytest.mark.parametrize('n', [1, 2, 4, 6])
def test_random_tasks_are_solvable_over_many_seeds(n):
    for seed in range(50):
        task = random_task(n, seed)
        assert task.name == f'random_{n}obj_seed{seed}'
        _assert_good_random_task(task, n)


@pytest.mark.parametrize('n', [1, 2, 4, 6])
def test_random_task_is_deterministic_per_seed(n):
    a, b, c = random_task(n, 7), random_task(n, 7), random_task(n, 8)
    assert a == b and a.to_dict() == b.to_dict()
    assert a.initial != c.initial and a.goals != c.goals


def test_random_task_options():
    big = random_task(2, 0, workspace=((-0.3, -0.25), (0.3, 0.25)), region_size=(0.05, 0.06),
                      region_margin=0.05, min_goal_distance=0.1)
    assert big.workspace == ((-0.3, -0.25), (0.3, 0.25))
    for o in big.initial['objects']:
        assert big.goals[o['name']].distance(o['xy']) >= 0.1
    for r in big.goals.values():
        assert r.size.min() >= 0.05 and r.size.max() <= 0.06 and r.inside(*big.workspace, margin=0.05)
    assert solvability_problems(big, min_goal_distance=0.1) == []


@pytest.mark.parametrize('kwargs, match', [
    ({'num_objects': 0}, 'num_objects'),
    ({'num_objects': 10}, 'num_objects'),
    ({'num_objects': 2.0}, 'num_objects'),
    ({'num_objects': True}, 'num_objects'),
    ({'region_size': (0.1, 0.08)}, 'region_size'),
    ({'region_size': (0.0, 0.1)}, 'region_size'),
    ({'region_size': (math.nan, 0.1)}, 'region_size'),
    ({'region_size': 0.1}, 'region_size'),
    ({'region_margin': -0.01}, 'region_margin'),
    ({'min_goal_distance': math.nan}, 'min_goal_distance'),
    ({'workspace': ((0.2, 0.2), (-0.2, -0.2))}, 'workspace'),
    ({'region_size': (0.3, 0.3), 'max_scene_tries': 5}, 'no solvable'),
    ({'num_objects': 6, 'region_size': (0.15, 0.15), 'max_scene_tries': 5}, 'no solvable 6-object task'),
])
def test_random_task_errors(kwargs, match):
    args = {'num_objects': 2, 'seed': 0, **kwargs}
    with pytest.raises(TaskError, match=match):
        random_task(**args)


# ---------------------------------------------------------------------------------------------- simulator
def test_to_scene_needs_an_initial_scene_and_palette_names():
    with pytest.raises(TaskError, match='no initial scene'):
        Task({'blue': BIN}).to_scene()
    task = Task({'blue': BIN}, {'objects': [{'name': 'blue', 'size': (0.04, 0.04), 'xy': (0.1, -0.1), 'yaw': 0.0},
                                            {'name': 'teal', 'size': (0.04, 0.04), 'xy': (-0.1, -0.1), 'yaw': 0.0}],
                                'pusher': {'xy': (0.0, -0.17)}})
    with pytest.raises(TaskError, match="unknown object color 'teal'"):
        task.to_scene()


def test_scene_round_trip_through_initial():
    from nerfdyn_sim.cell import CellConfig, Scene, sample_scene

    scene = sample_scene(np.random.default_rng(2), 4, CellConfig(), seed=2)
    initial = initial_from_scene(scene)
    task = Task({o.name: GoalRegion(o.name, -0.01, -0.01, 0.01, 0.01) for o in scene.objects}, initial)
    again = task.to_scene(seed=2)
    assert isinstance(again, Scene)
    assert again.to_dict() == scene.to_dict()


@pytest.mark.parametrize('make', [lambda: load_task(EXAMPLE), lambda: random_task(4, 3), lambda: random_task(6, 1)])
def test_to_scene_builds_in_the_real_cell(make):
    from nerfdyn_sim.cameras import RigConfig
    from nerfdyn_sim.cell import CellConfig, PushingCell

    task = make()
    scene = task.to_scene(seed=9)
    with PushingCell(CellConfig(), RigConfig(width=64, height=64)) as cell:
        cell.build(scene)                  # builds and lets the objects settle
        poses = cell.object_poses()
        assert [o.name for o in cell.scene.objects] == [o['name'] for o in task.initial['objects']]
        for o, pose in zip(task.initial['objects'], poses, strict=True):
            assert np.hypot(*(pose[:2] - np.array(o['xy']))) < 0.01, o['name']
            assert abs(pose[2] - cell.config.box_height / 2) < 0.005
        assert np.hypot(*(cell.pusher_pose()[:2] - np.array(task.initial['pusher']['xy']))) < 0.01
        assert cell.objects_outside_workspace() == []
        centers = {o.name: p[:2] for o, p in zip(cell.scene.objects, poses, strict=True)}
        assert task.cost(centers) == len(task.goals)


def test_constants_match_the_simulator():
    from nerfdyn_sim.cell import CellConfig

    cfg = CellConfig()
    assert cfg.pusher_radius == PUSHER_RADIUS
    assert (cfg.workspace_min[:2], cfg.workspace_max[:2]) == DEFAULT_WORKSPACE


def test_module_imports_neither_rclpy_nor_pybullet():
    code = ('import sys\nimport nerfdyn_planner.tasks\n'
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'pybullet', 'torch')"
            " or m == 'nerfdyn_sim.cell'))\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == '[]', out.stdout
