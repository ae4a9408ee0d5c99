"""Box-sorting tasks (paper, Appendix "Planning and Execution Results on Box Sorting Task").

Every object, named as in the object table (``blue``, ``yellow``, ...), must end with its center in
its goal region, an axis-aligned rectangle on the table. The cost is the paper's sparse one: the
number of objects outside their region.

A task may carry the initial scene of a benchmark (object sizes, xy, yaw and the pusher's start) as
plain data; ``Task.to_scene`` turns it into a ``nerfdyn_sim.cell.Scene``. Only ``to_scene`` and
``random_task`` need the simulator, and they import it lazily, so the planner node can load tasks
without pybullet.

Units: meters and radians, world frame (table top z = 0). Arrays of points are (..., 2) or (..., 3)
with the last axis (x, y[, z]); z is ignored.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from nerfdyn_common.cell import PUSHER_RADIUS, WORKSPACE_XY

if TYPE_CHECKING:   # the simulator imports pybullet: only for type hints here
    from nerfdyn_sim.cell import CellConfig, Scene

DEFAULT_WORKSPACE: tuple[tuple[float, float], tuple[float, float]] = WORKSPACE_XY
# which goals a plan is made for (PlanningSession): all at once (the paper), or one box at a time, the
# one nearest its region first, while the boxes already placed are held where they are
BOX_ORDERS = ('together', 'nearest_first')
PUSH_CLEARANCE = 0.005    # gap between pusher and box when the pusher sits behind the box

def check_box_order(box_order: str) -> None:
    """ValueError unless ``box_order`` is one of ``BOX_ORDERS``."""
    if box_order not in BOX_ORDERS:
        raise ValueError(f'box_order must be one of {", ".join(BOX_ORDERS)}, got {box_order!r}')


class SimulatorMissing(ImportError):
    """A tool that drives the simulator runs where nerfdyn_sim or pybullet is not installed."""


def simulator(module: str) -> Any:
    """``nerfdyn_sim.<module>``, imported now; ``SimulatorMissing`` saying what to install if it cannot be.

    The planner installs without the simulator (a real cell has none); only random tasks, ``Task.to_scene``
    and plan_benchmark need it.
    """
    try:
        return importlib.import_module(f'nerfdyn_sim.{module}')
    except ImportError as exc:
        raise SimulatorMissing(f'this needs the simulator: the nerfdyn_sim package with pybullet '
                               f'(missing: {exc.name or exc}); build nerfdyn_sim in the workspace and '
                               f'pip install pybullet') from exc


DEFAULT_TASK = 'two_box_sorting.yaml'


def default_task_path() -> Path:
    """The packaged task: share/nerfdyn_planner/config/tasks/two_box_sorting.yaml (or the source tree's);
    planner_node's and the demo's default."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory('nerfdyn_planner')) / 'config' / 'tasks' / DEFAULT_TASK)
    except (ImportError, LookupError, ValueError):
        pass
    candidates.append(Path(__file__).resolve().parent.parent / 'config' / 'tasks' / DEFAULT_TASK)
    return next((c for c in candidates if c.is_file()), candidates[-1])


_TASK_KEYS = {'name', 'workspace', 'goals', 'initial'}
_REGION_KEYS = {'xmin', 'ymin', 'xmax', 'ymax'}
_INITIAL_KEYS = {'objects', 'pusher'}
_OBJECT_KEYS = {'name', 'size', 'xy', 'yaw'}
_PUSHER_KEYS = {'xy'}


class TaskError(ValueError):
    """A task (file) that makes no sense: the message says which entry and why."""


# ---------------------------------------------------------------------------------------------- regions
@dataclass(frozen=True)
class GoalRegion:
    """The axis-aligned rectangle [xmin, xmax] × [ymin, ymax] (meters, inclusive) object ``name`` must reach."""

    name: str
    xmin: float
    ymin: float
    xmax: float
    ymax: float

    def __post_init__(self) -> None:
        where = f'goal region {self.name!r}'
        if not isinstance(self.name, str) or not self.name:
            raise TaskError(f'goal region name must be a non-empty string, got {self.name!r}')
        for k in ('xmin', 'ymin', 'xmax', 'ymax'):
            object.__setattr__(self, k, _number(getattr(self, k), f'{where}: {k}'))
        if self.xmin >= self.xmax:
            raise TaskError(f'{where}: xmin ({self.xmin}) must be < xmax ({self.xmax})')
        if self.ymin >= self.ymax:
            raise TaskError(f'{where}: ymin ({self.ymin}) must be < ymax ({self.ymax})')

    @property
    def center(self) -> np.ndarray:
        """(2,) the rectangle's center."""
        return np.array([(self.xmin + self.xmax) / 2, (self.ymin + self.ymax) / 2])

    @property
    def size(self) -> np.ndarray:
        """(2,) width (x) and height (y)."""
        return np.array([self.xmax - self.xmin, self.ymax - self.ymin])

    def contains(self, xy) -> bool | np.ndarray:
        """Whether points lie in the rectangle (boundary included; NaN is never inside).

        Args:
            xy: (2,) / (3,) one point, or (..., 2) / (..., 3) points.
        Returns:
            a bool for one point, else a (...) bool array.
        """
        p = _points(xy)
        x, y = p[..., 0], p[..., 1]
        inside = (x >= self.xmin) & (x <= self.xmax) & (y >= self.ymin) & (y <= self.ymax)
        return bool(inside) if inside.ndim == 0 else inside

    def distance(self, xy) -> float | np.ndarray:
        """Euclidean distance (m) from points to the rectangle: 0 inside, NaN for NaN input.

        Args / returns shaped as in ``contains`` (float for one point).
        """
        p = _points(xy)
        dx = np.maximum(np.maximum(self.xmin - p[..., 0], p[..., 0] - self.xmax), 0.0)
        dy = np.maximum(np.maximum(self.ymin - p[..., 1], p[..., 1] - self.ymax), 0.0)
        d = np.hypot(dx, dy)
        return float(d) if d.ndim == 0 else d

    def overlaps(self, other: GoalRegion, gap: float = 0.0) -> bool:
        """Whether the two rectangles, each grown by ``gap`` / 2, intersect (touching counts)."""
        return not (self.xmax + gap < other.xmin or other.xmax + gap < self.xmin
                    or self.ymax + gap < other.ymin or other.ymax + gap < self.ymin)

    def inside(self, lo, hi, margin: float = 0.0) -> bool:
        """Whether the rectangle lies within the box [lo + margin, hi - margin] ((2,) corners)."""
        return (self.xmin >= lo[0] + margin and self.ymin >= lo[1] + margin
                and self.xmax <= hi[0] - margin and self.ymax <= hi[1] - margin)

    def to_dict(self) -> dict[str, float]:
        return {'xmin': self.xmin, 'ymin': self.ymin, 'xmax': self.xmax, 'ymax': self.ymax}


def _points(xy) -> np.ndarray:
    p = np.asarray(xy, dtype=np.float64)
    if p.ndim == 0 or p.shape[-1] not in (2, 3):
        raise ValueError(f'points must be shaped (..., 2) or (..., 3), got shape {p.shape}')
    return p


# ---------------------------------------------------------------------------------------------- tasks
@dataclass
class Task:
    """A box-sorting task.

    Attributes:
        goals: object name -> its goal region (``region.name`` equals the key).
        initial: optional benchmark scene, normalized to
            ``{'objects': [{'name', 'size': (length, width), 'xy': (x, y), 'yaw'}, ...],
            'pusher': {'xy': (x, y)}}`` (meters, radians; objects in label order). Every goal's
            object must be in it; extra objects are distractors without a goal.
        workspace: ((xmin, ymin), (xmax, ymax)) the table area regions and objects must lie in.
        name: free text for logs and benchmark reports.
    """

    goals: dict[str, GoalRegion]
    initial: dict | None = None
    workspace: tuple[tuple[float, float], tuple[float, float]] = DEFAULT_WORKSPACE
    name: str = ''

    def __post_init__(self) -> None:
        self.workspace = _workspace(self.workspace)
        lo, hi = self.workspace
        if not isinstance(self.goals, Mapping) or not self.goals:
            raise TaskError('a task needs at least one goal region')
        self.goals = dict(self.goals)
        for key, region in self.goals.items():
            if not isinstance(region, GoalRegion):
                raise TaskError(f'goal {key!r} must be a GoalRegion, got {type(region).__name__}')
            if region.name != key:
                raise TaskError(f'goal {key!r} holds a region named {region.name!r}')
            if not region.inside(lo, hi):
                raise TaskError(f'goal region {key!r} {region.to_dict()} is not inside the workspace {lo}..{hi}')
        if self.initial is not None:
            self.initial = _initial(self.initial, self.workspace)
            names = {o['name'] for o in self.initial['objects']}
            missing = sorted(set(self.goals) - names)
            if missing:
                raise TaskError(f'initial scene lacks the object(s) of goal(s) {missing}')

    @property
    def object_names(self) -> list[str]:
        """Names of the objects with a goal, in goal order."""
        return list(self.goals)

    def cost(self, centers: Mapping[str, Any]) -> int:
        """The sparse cost: how many goal objects are outside their region.

        Args:
            centers: object name -> (2,) or (3,) center (m). An object missing from ``centers``
                (e.g. not detected) or with a NaN center counts as outside: never a false success.
        """
        outside = 0
        for name, region in self.goals.items():
            if name not in centers:
                outside += 1
                continue
            xy = np.asarray(centers[name], dtype=np.float64)
            if xy.shape not in ((2,), (3,)):
                raise ValueError(f'cost: center of {name!r} must be (2,) or (3,), got {xy.shape} (batches: costs)')
            outside += not region.contains(xy)
        return outside

    def costs(self, centers: Mapping[str, Any]) -> np.ndarray:
        """Batched ``cost``: ``centers`` maps names to (B, 2) or (B, 3) arrays; returns (B,) int64."""
        batch = {len(np.asarray(v)) for v in centers.values()}
        if len(batch) != 1:
            raise ValueError(f'costs: all center arrays need the same batch size, got {sorted(batch)}')
        out = np.zeros(batch.pop(), dtype=np.int64)
        for name, region in self.goals.items():
            out += 1 if name not in centers else ~region.contains(np.atleast_2d(centers[name]))
        return out

    def solved(self, centers: Mapping[str, Any]) -> bool:
        """Whether every goal object's center lies in its region."""
        return self.cost(centers) == 0

    def initial_centers(self) -> dict[str, np.ndarray]:
        """name -> (2,) initial xy of every object of the initial scene (empty without one)."""
        if self.initial is None:
            return {}
        return {o['name']: np.array(o['xy']) for o in self.initial['objects']}

    def to_dict(self) -> dict:
        """Plain lists/floats/strings, as written to YAML."""
        d: dict[str, Any] = {}
        if self.name:
            d['name'] = self.name
        d['workspace'] = {'min': list(self.workspace[0]), 'max': list(self.workspace[1])}
        d['goals'] = {k: r.to_dict() for k, r in self.goals.items()}
        if self.initial is not None:
            d['initial'] = {
                'objects': [{'name': o['name'], 'size': list(o['size']), 'xy': list(o['xy']), 'yaw': o['yaw']}
                            for o in self.initial['objects']],
                'pusher': {'xy': list(self.initial['pusher']['xy'])},
            }
        return d

    @staticmethod
    def from_dict(d: Any) -> Task:
        """Parse ``to_dict``'s format; raises ``TaskError`` naming the bad entry."""
        if not isinstance(d, Mapping):
            raise TaskError(f'a task must be a mapping, got {type(d).__name__}')
        _no_unknown_keys(d, _TASK_KEYS, 'task')
        if 'goals' not in d:
            raise TaskError("task has no 'goals'")
        goals_in = d['goals']
        if not isinstance(goals_in, Mapping) or not goals_in:
            raise TaskError("'goals' must be a non-empty mapping: object name -> {xmin, ymin, xmax, ymax}")
        goals = {}
        for name, r in goals_in.items():
            where = f'goal {name!r}'
            if not isinstance(r, Mapping):
                raise TaskError(f'{where} must be a mapping with xmin, ymin, xmax, ymax')
            _no_unknown_keys(r, _REGION_KEYS, where)
            missing = sorted(_REGION_KEYS - set(r))
            if missing:
                raise TaskError(f'{where} lacks {missing}')
            goals[str(name)] = GoalRegion(str(name), r['xmin'], r['ymin'], r['xmax'], r['ymax'])
        workspace = DEFAULT_WORKSPACE
        if 'workspace' in d:
            w = d['workspace']
            if not isinstance(w, Mapping) or set(w) != {'min', 'max'}:
                raise TaskError(f"'workspace' must be {{min: [x, y], max: [x, y]}}, got {w!r}")
            workspace = (w['min'], w['max'])
        name = d.get('name', '')
        if not isinstance(name, str):
            raise TaskError(f"'name' must be a string, got {name!r}")
        return Task(goals, d.get('initial'), workspace, name)

    def to_scene(self, config: CellConfig | None = None, seed: int = -1) -> Scene:
        """The initial scene as a ``nerfdyn_sim.cell.Scene`` for ``PushingCell.build`` (imports the sim).

        Box heights, the pusher's size and the push height come from ``config`` (default
        ``CellConfig()``); colors from the sim palette, so object names must be palette colors.
        """
        scene_from_layout = simulator('cell').scene_from_layout

        if self.initial is None:
            raise TaskError(f'task {self.name!r} has no initial scene')
        try:
            return scene_from_layout(self.initial, config, seed)
        except (KeyError, ValueError) as exc:
            raise TaskError(str(exc.args[0])) from None


def initial_from_scene(scene: Scene) -> dict:
    """A ``Task.initial`` dict from a ``nerfdyn_sim.cell.Scene`` (sizes' height and z dropped)."""
    return {
        'objects': [{'name': o.name, 'size': (float(o.size[0]), float(o.size[1])),
                     'xy': (float(o.position[0]), float(o.position[1])), 'yaw': float(o.yaw)}
                    for o in scene.objects],
        'pusher': {'xy': (float(scene.pusher.position[0]), float(scene.pusher.position[1]))},
    }


# ---------------------------------------------------------------------------------------------- YAML
def load_task(path: str | Path) -> Task:
    """Read a task YAML file (format: ``Task.to_dict``); raises ``TaskError`` naming the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise TaskError(f'task file not found: {path}') from None
    except OSError as exc:
        raise TaskError(f'cannot read task file {path}: {exc}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise TaskError(f'{path}: not valid YAML: {exc}') from None
    try:
        return Task.from_dict(data)
    except TaskError as exc:
        raise TaskError(f'{path}: {exc}') from None


def save_task(task: Task, path: str | Path) -> None:
    """Write ``task`` as YAML (floats in full precision: ``load_task`` gives the same task back)."""
    path = Path(path)
    header = '# nerfdyn box-sorting task: object name -> goal region (meters, world frame); see nerfdyn_planner.tasks\n'
    path.write_text(header + yaml.safe_dump(task.to_dict(), sort_keys=False, default_flow_style=None))


# ---------------------------------------------------------------------------------------------- solvability
def push_geometry(xy, region: GoalRegion, object_radius: float,
                  pusher_radius: float = PUSHER_RADIUS, clearance: float = PUSH_CLEARANCE) -> dict[str, np.ndarray]:
    """The straight push of an object from ``xy`` to its region's center.

    The pusher starts behind the object (opposite the push direction) at ``object_radius +
    pusher_radius + clearance`` from its center and moves parallel to the object's path.

    Returns:
        dict of (2,) arrays: ``direction`` (unit), ``approach`` (pusher start), ``goal`` (object
        center at the end) and ``push_end`` (pusher at the end).
    """
    c = np.asarray(xy, dtype=np.float64)[:2]
    g = region.center
    delta = g - c
    direction = delta / max(float(np.hypot(*delta)), 1e-12)
    standoff = object_radius + pusher_radius + clearance
    return {'direction': direction, 'approach': c - standoff * direction, 'goal': g,
            'push_end': g - standoff * direction}


def solvability_problems(task: Task, pusher_radius: float = PUSHER_RADIUS, clearance: float = PUSH_CLEARANCE,
                         min_goal_distance: float = 0.0) -> list[str]:
    """Why the task's initial scene may not be solvable by straight pushes (empty list: it is).

    "Solvable" here means, for every goal object (radius = half its footprint diagonal):
    - the pusher's approach point behind the object and its end point (``push_geometry``) lie in the
      workspace shrunk by the pusher's radius (the workspace is convex, so the whole pusher path does),
    - the object fits in the workspace at its region's center (so its whole straight path does),
    - at the region's center it does not touch any other object's initial footprint, nor any other
      goal object sitting at its own region's center (the goals can all hold at once),
    - it starts outside its region, at least ``min_goal_distance`` from it.
    """
    if task.initial is None:
        return ['no initial scene']
    lo, hi = (np.asarray(w, dtype=np.float64) for w in task.workspace)
    objs = {o['name']: o for o in task.initial['objects']}
    radius = {n: float(np.hypot(*o['size'])) / 2 for n, o in objs.items()}
    problems = []
    for name, region in task.goals.items():
        o = objs[name]
        geo = push_geometry(o['xy'], region, radius[name], pusher_radius, clearance)
        for key in ('approach', 'push_end'):
            if not _in_box(geo[key], lo + pusher_radius, hi - pusher_radius):
                problems.append(f'{name}: pusher {key} point {np.round(geo[key], 4).tolist()} is outside the workspace')
        if not _in_box(geo['goal'], lo + radius[name], hi - radius[name]):
            problems.append(f'{name}: does not fit in the workspace at its goal center')
        for other, p in objs.items():
            if other != name and np.hypot(*(geo['goal'] - np.asarray(p['xy']))) <= radius[name] + radius[other]:
                problems.append(f'{name}: at its goal center it would touch {other} where {other} starts')
        for other, r in task.goals.items():
            if other != name and other in objs and (
                    np.hypot(*(geo['goal'] - r.center)) <= radius[name] + radius[other]):
                problems.append(f'{name} and {other} would touch at their goal centers')
        d = region.distance(o['xy'])
        if region.contains(o['xy']) or d < min_goal_distance:
            problems.append(f'{name}: starts {d:.3f} m from its goal region (needs >= {min_goal_distance})')
    return problems


def _in_box(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    return bool(np.all(p >= lo) and np.all(p <= hi))


# ---------------------------------------------------------------------------------------------- random tasks
@dataclass(frozen=True)
class _RegionRules:
    """``random_task``'s rules for goal regions (meters); see its arguments."""

    size_range: tuple[float, float]
    margin: float
    gap: float
    min_goal_distance: float
    pusher_radius: float
    candidates: int


def random_task(num_objects: int, seed: int, workspace=DEFAULT_WORKSPACE, region_size=(0.08, 0.1), *,
                region_margin: float = 0.02, region_gap: float = 0.01, min_goal_distance: float = 0.06,
                candidates: int = 256, max_scene_tries: int = 500, cell_config: CellConfig | None = None) -> Task:
    """A random solvable box-sorting task with ``num_objects`` boxes; the same seed gives the same task.

    The scene (box sides 3–8 cm, non-overlapping placement, a pusher start clear of the boxes) comes
    from the simulator's own ``sample_scene``, as in the data sets; goal regions are then sampled
    around it so that ``solvability_problems(task, min_goal_distance=min_goal_distance)`` is empty.
    Imports the simulator (pybullet) lazily.

    Args:
        workspace: ((xmin, ymin), (xmax, ymax)) in m; ignored for the scene if ``cell_config`` is given.
        region_size: (min, max) side length of a region in m, each side drawn uniformly.
        region_margin: every region lies this far inside the workspace.
        region_gap: minimum clearance between two regions.
        min_goal_distance: every object starts at least this far from its region (and outside all regions).
        candidates: regions drawn (and checked at once) per object and attempt.
        max_scene_tries: scenes sampled before giving up.
    Raises:
        TaskError: bad arguments, or no such task found in ``max_scene_tries`` scenes.
    """
    sim_cell, palette = simulator('cell'), simulator('palette')
    CellConfig, sample_scene, MAX_OBJECTS = sim_cell.CellConfig, sim_cell.sample_scene, palette.MAX_OBJECTS

    if isinstance(num_objects, bool) or not isinstance(num_objects, int | np.integer) \
            or not 1 <= num_objects <= MAX_OBJECTS:
        raise TaskError(f'num_objects must be an integer in 1..{MAX_OBJECTS}, got {num_objects!r}')
    smin, smax = _pair(region_size, 'region_size')
    if not 0 < smin <= smax:
        raise TaskError(f'region_size must be 0 < min <= max, got {region_size!r}')
    for name, v in (('region_margin', region_margin), ('region_gap', region_gap),
                    ('min_goal_distance', min_goal_distance)):
        if _number(v, name) < 0:
            raise TaskError(f'{name} must be >= 0, got {v}')
    if cell_config is None:
        lo, hi = _workspace(workspace)
        cell_config = CellConfig(workspace_min=(*lo, 0.0), workspace_max=(*hi, 0.1))
    lo = np.array(cell_config.workspace_min[:2], dtype=np.float64)
    hi = np.array(cell_config.workspace_max[:2], dtype=np.float64)
    rules = _RegionRules((smin, smax), region_margin, region_gap, min_goal_distance,
                         float(cell_config.pusher_radius), candidates)
    rng = np.random.default_rng(seed)
    for _ in range(max_scene_tries):
        try:
            scene = sample_scene(rng, int(num_objects), cell_config, seed)
        except RuntimeError:   # too crowded for this draw: try another scene
            continue
        xy = np.array([o.position[:2] for o in scene.objects])                       # (N, 2)
        rad = np.array([np.hypot(o.size[0], o.size[1]) / 2 for o in scene.objects])  # (N,)
        goals: dict[str, GoalRegion] = {}
        for i, o in enumerate(scene.objects):
            region = _sample_region(rng, i, xy, rad, list(goals.values()), lo, hi, rules)
            if region is None:   # this scene leaves no room for a region: resample the scene
                break
            goals[o.name] = GoalRegion(o.name, *region)
        else:
            return Task(goals, initial_from_scene(scene), (tuple(lo.tolist()), tuple(hi.tolist())),
                        name=f'random_{num_objects}obj_seed{seed}')
    raise TaskError(f'no solvable {num_objects}-object task found in {max_scene_tries} scenes (seed {seed})')


def _sample_region(rng: np.random.Generator, i: int, xy: np.ndarray, rad: np.ndarray, placed: list[GoalRegion],
                   lo: np.ndarray, hi: np.ndarray, rc: _RegionRules) -> tuple[float, float, float, float] | None:
    """One goal rectangle (xmin, ymin, xmax, ymax) for object ``i`` meeting every ``random_task`` rule, or None.

    ``xy`` (N, 2) and ``rad`` (N,) are all objects' initial centers and footprint radii; the checks
    mirror ``solvability_problems`` on K candidates at once.
    """
    k = rc.candidates
    size = rng.uniform(*rc.size_range, size=(k, 2))
    half = size / 2
    low, high = lo + rc.margin + half, hi - rc.margin - half
    if np.any(low > high):
        return None
    center = rng.uniform(low, high)                                              # (K, 2)
    # Clipping only removes float rounding, so a region never pokes past the margin by 1e-17.
    rmin = np.maximum(center - half, lo + rc.margin)
    rmax = np.minimum(center + half, hi - rc.margin)
    ok = np.ones(k, dtype=bool)
    # Every object starts outside every region; its own at least min_goal_distance away.
    for j in range(len(xy)):
        d = np.hypot(*np.maximum(np.maximum(rmin - xy[j], xy[j] - rmax), 0.0).T)
        ok &= d >= (rc.min_goal_distance if j == i else 1e-9)
    for r in placed:   # regions apart by region_gap, and the goal objects apart at their centers
        ok &= ((rmax[:, 0] + rc.gap < r.xmin) | (r.xmax + rc.gap < rmin[:, 0])
               | (rmax[:, 1] + rc.gap < r.ymin) | (r.ymax + rc.gap < rmin[:, 1]))
    for j, r in enumerate(placed):
        ok &= np.hypot(*(center - r.center).T) > rad[i] + rad[j]
    # The object at its goal center touches no other object where that one starts.
    for j in range(len(xy)):
        if j != i:
            ok &= np.hypot(*(center - xy[j]).T) > rad[i] + rad[j]
    # It fits in the workspace there; the pusher's approach and end points are in the workspace.
    ok &= np.all((center >= lo + rad[i]) & (center <= hi - rad[i]), axis=1)
    delta = center - xy[i]
    direction = delta / np.maximum(np.hypot(*delta.T), 1e-12)[:, None]
    standoff = rad[i] + rc.pusher_radius + PUSH_CLEARANCE
    for p in (xy[i] - standoff * direction, center - standoff * direction):
        ok &= np.all((p >= lo + rc.pusher_radius) & (p <= hi - rc.pusher_radius), axis=1)
    hits = np.flatnonzero(ok)
    if len(hits) == 0:
        return None
    a, b = rmin[hits[0]], rmax[hits[0]]
    return float(a[0]), float(a[1]), float(b[0]), float(b[1])


# ---------------------------------------------------------------------------------------------- parsing helpers
def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TaskError(f'{where} must be a number, got {value!r}')
    v = float(value)
    if not math.isfinite(v):
        raise TaskError(f'{where} must be finite, got {value!r}')
    return v


def _pair(value: Any, where: str) -> tuple[float, float]:
    if isinstance(value, str | bytes | Mapping) or not hasattr(value, '__len__') or len(value) != 2:
        raise TaskError(f'{where} must be a pair [a, b], got {value!r}')
    return _number(value[0], f'{where}[0]'), _number(value[1], f'{where}[1]')


def _workspace(value: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    if isinstance(value, str | bytes | Mapping) or not hasattr(value, '__len__') or len(value) != 2:
        raise TaskError(f'workspace must be ((xmin, ymin), (xmax, ymax)), got {value!r}')
    lo, hi = _pair(value[0], 'workspace min'), _pair(value[1], 'workspace max')
    if not (lo[0] < hi[0] and lo[1] < hi[1]):
        raise TaskError(f'workspace min {lo} must be below max {hi} on both axes')
    return lo, hi


def _no_unknown_keys(d: Mapping, allowed: set[str], where: str) -> None:
    unknown = sorted(str(k) for k in set(d) - allowed)
    if unknown:
        raise TaskError(f'{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}')


def _initial(value: Any, workspace) -> dict:
    """Validate and normalize ``Task.initial`` (see ``Task``)."""
    lo, hi = workspace
    if not isinstance(value, Mapping):
        raise TaskError(f"'initial' must be a mapping with 'objects' and 'pusher', got {value!r}")
    _no_unknown_keys(value, _INITIAL_KEYS, 'initial')
    if set(value) != _INITIAL_KEYS:
        raise TaskError(f"'initial' needs both 'objects' and 'pusher', got {sorted(value)}")

    def in_workspace(xy: tuple[float, float], where: str) -> tuple[float, float]:
        if not (lo[0] <= xy[0] <= hi[0] and lo[1] <= xy[1] <= hi[1]):
            raise TaskError(f'{where} {xy} is outside the workspace {lo}..{hi}')
        return xy

    objects_in = value['objects']
    if isinstance(objects_in, str | bytes | Mapping) or not hasattr(objects_in, '__iter__'):
        raise TaskError(f"'initial.objects' must be a list, got {objects_in!r}")
    objects = []
    for k, o in enumerate(objects_in):
        where = f'initial object #{k}'
        if not isinstance(o, Mapping):
            raise TaskError(f'{where} must be a mapping with {sorted(_OBJECT_KEYS)}')
        _no_unknown_keys(o, _OBJECT_KEYS, where)
        missing = sorted(_OBJECT_KEYS - set(o))
        if missing:
            raise TaskError(f'{where} lacks {missing}')
        if not isinstance(o['name'], str) or not o['name']:
            raise TaskError(f'{where}: name must be a non-empty string, got {o["name"]!r}')
        where = f'initial object {o["name"]!r}'
        size = _pair(o['size'], f'{where} size')
        if min(size) <= 0:
            raise TaskError(f'{where} size {size} must be positive (length, width in m)')
        objects.append({'name': o['name'], 'size': size, 'xy': in_workspace(_pair(o['xy'], f'{where} xy'), where),
                        'yaw': _number(o['yaw'], f'{where} yaw')})
    names = [o['name'] for o in objects]
    if len(set(names)) != len(names):
        raise TaskError(f'initial objects have duplicate names: {names}')
    p = value['pusher']
    if not isinstance(p, Mapping):
        raise TaskError(f"'initial.pusher' must be a mapping {{xy: [x, y]}}, got {p!r}")
    _no_unknown_keys(p, _PUSHER_KEYS, 'initial pusher')
    if 'xy' not in p:
        raise TaskError("'initial.pusher' lacks 'xy'")
    return {'objects': objects, 'pusher': {'xy': in_workspace(_pair(p['xy'], 'initial pusher xy'), 'pusher')}}
