"""Latent-space RRT (paper Appendix D, Algorithm 2) over the model API.

The tree grows in the model's latent space from the encoded observation. Targets g are sampled in
center-of-mass space (xy of every object and the pusher), biased to low cost (goal objects placed in
their goal regions) and to interaction (the pusher placed behind an object, on the side away from its
goal); the node to expand is the one whose predicted centers are nearest to g; the action is random
(a planar pusher translation of ``step`` meters) or, with probability ``steer``, steered: round the
object the target pushes, onto the line behind it, then through it toward its goal (our addition; the
paper's search is ``steer=0``); the model predicts the child; the sparse goal cost (objects outside
their regions) comes from the model's own predicted centers. Before the search, greedy push sequences
(each object in turn pushed along the steered line into its region) are rolled out in the model and the
best becomes a branch of the tree (``push_rollouts``, ours; 0 is the paper's search; when one solves the
task, there is no search). After the search, the path's free-space
pusher moves (to the solution, or to the best node when unsolved) are straightened where the model
confirms no object moves (``shortcut``). Nothing here reads
simulator ground truth. Expansions run in batches (one batched model call per ``batch`` children).

The model is anything with ``step_batch(states, actions (B, 2)) -> states`` whose states carry
``com`` (m, 3), ``labels`` (m,) and ``pusher`` (an index) — :class:`nerfdyn_model.world_model.WorldModel`.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from nerfdyn_common import cell
from nerfdyn_planner.tasks import Task

NODE_SELECTION = ('nearest', 'random')


@dataclass(frozen=True)
class RRTConfig:
    """Budgets (samples = tree size, seconds), sampling biases and the action space (meters)."""

    max_samples: int = 3000
    max_seconds: float = 60.0
    batch: int = 16
    step: float = cell.MAX_STEP
    directions: int = 16                  # actions point in one of these directions (0: any angle)
    steer: float = 0.9                    # P(the action is steered instead of random): toward the target's
                                          # pusher position, or, for a goal-biased target, around and behind
                                          # the object and then through it toward its goal (push_steer). The
                                          # paper has no steering function (0)
    align_tolerance: float = 0.008        # m: the pusher pushes once it is this close to the line behind the object
                                          # (further off, a push turns the box and slides it sideways)
    contact_tolerance: float = 0.02       # m: a pusher already at the object's back (within this of the line) keeps
                                          # pushing, aimed through a point ahead of the object on the line, which
                                          # steers it back onto the line, instead of backing off to re-align (0: off)
    push_rollouts: int = 8                # before the search, roll out this many greedy push sequences in the model
                                          # (each object in turn pushed along its steered line into its region, in
                                          # several orders and aim points) and seed the tree with the best (0: off)
    push_rollout_steps: int = 80          # the longest such sequence, per object to push
    push_detour: bool = False             # push rollouts take an object round another one lying across its straight
                                          # line to the aim point (closer than touching plus clearance), instead of
                                          # shoving that one on (footprint models; off: the straight line)
    step_cost: float = 0.0                # m: an unsolved plan ends at the lowest-cost node whose distance to the goals
                                          # plus this much per step from the root is least (0: the nearest, however
                                          # long its path); a solved plan ends at the first solution
    shortcut: bool = True                 # replace the plan's free-space pusher moves by straight ones the
                                          # model confirms move no object (path smoothing after the search)
    free_motion: float = 0.002            # m: an object moving less than this in a step is not being pushed
    goal_bias: float = 0.5                # P(target pushes one object toward its goal, pusher behind it)
    progress_quantile: float = 1.0        # the low-cost reference nodes of goal-biased targets: those of the
                                          # lowest cost within this quantile of distance to the goals (1: all of
                                          # the lowest cost; smaller is greedier, extending the best progress)
    uniform_pusher: float = 0.2           # P(the pusher's target coordinate is uniform in the workspace)
    behind_distance: tuple[float, float] = (0.03, 0.07)   # pusher distance behind the object's center; with a
                                          # model that knows footprints, added to the touching distance instead
    clearance: float = 0.015              # m: steered moves round an object keep this gap (footprint models)
    pusher_weight: float = 0.5            # weight of the pusher's coordinates in the metric d
    node_selection: str = 'nearest'       # 'random': the paper's control-tree baseline
    workspace_min: tuple[float, float] = cell.WORKSPACE_XY[0]
    workspace_max: tuple[float, float] = cell.WORKSPACE_XY[1]
    pusher_margin: float = 0.02           # the pusher stays this far inside the workspace
    object_margin: float = 0.04           # children with a predicted object center closer than this (m) to the
                                          # workspace border are pruned: there the pusher has no room behind it
                                          # and the encoder's grid cuts the box (centers biased inward ~2 cm)
    border_slack: float = 0.0             # m: when the observation already has objects past that margin, nodes
                                          # may have up to this much more summed violation than the root (the model's
                                          # jitter of an untouched box then prunes fewer children; 0: only the
                                          # parent's counts). Off: 5 mm let boxes be pushed off the table (A/B)
    border_drift: bool = False            # keep a child whose border violation grows no more than that of its
                                          # parent's zero-action child: the model's own drift of a resting cluster
                                          # of boxes, which no action causes (one extra model step per such parent)
    moving_margin: float = 0.0            # m: an object the step moves (more than free_motion) is kept this much
                                          # further from the border than object_margin: a pushed box slides on past
                                          # where the model stops it, and one it shoves into a neighbour shoves that
                                          # on further than predicted (0: off, only object_margin). Moved: more than
                                          # in the parent's zero-action child (the model's drift is not the action's)
    chain_guard: bool = False             # a step may not bring a box another box shoves into the border band if
                                          # that box's push went on fully through their contact, summed along
                                          # the path (footprint models): the full model's sparse A sees a
                                          # chain's contact late and under-predicts how far the shoved box goes
    placed_guard: bool = False            # with chain_guard's summed shoves, a step may not take a box the model
                                          # keeps in its goal region out of it (footprint models): the full
                                          # model's chains knock placed boxes out of their regions
    stuck_expansions: int = 256           # stop a search whose first this many expansions all were pruned: the
                                          # tree cannot leave its root (0: never; only the time is saved)
    stuck_pushed_only: bool = False       # a search stopped stuck searches again with the dynamics' pushed_only
                                          # rule (a box moves only through contacts from the pusher), so the
                                          # model's drift of resting boxes cannot prune every child
    seed: int = 0

    def __post_init__(self) -> None:
        if self.node_selection not in NODE_SELECTION:
            raise ValueError(f'node_selection must be one of {NODE_SELECTION}, got {self.node_selection!r}')
        if not (self.contact_tolerance >= 0 and self.step_cost >= 0):
            raise ValueError('contact_tolerance and step_cost must be >= 0 (m)')
        if not (self.border_slack >= 0 and self.stuck_expansions >= 0 and self.moving_margin >= 0):
            raise ValueError('border_slack, moving_margin (m) and stuck_expansions must be >= 0')
        if self.push_rollouts < 0 or self.push_rollout_steps < 1:
            raise ValueError('push_rollouts must be >= 0 and push_rollout_steps >= 1')
        if self.max_samples < 1 or self.batch < 1 or self.max_seconds <= 0 or not self.step > 0:
            raise ValueError('max_samples, batch, max_seconds and step must be positive')
        if not 0.0 <= self.steer <= 1.0:
            raise ValueError(f'steer is a probability in [0, 1], got {self.steer}')
        if not 0.0 < self.progress_quantile <= 1.0:
            raise ValueError(f'progress_quantile must be in (0, 1], got {self.progress_quantile}')


# m: two boxes whose centers are closer than their footprint radii plus this touch, for ``chain_guard``
CHAIN_CONTACT_SLACK = 0.01


def shrunk_workspace(cfg: RRTConfig, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (2,) corners of ``cfg``'s workspace shrunk by ``margin`` (m) on every side."""
    return np.asarray(cfg.workspace_min) + margin, np.asarray(cfg.workspace_max) - margin


def border_violations(cfg: RRTConfig, centers: np.ndarray, pusher: int, margin: float | None = None) -> np.ndarray:
    """(B, m) how far (m, x and y summed) each object's center (B, m, 2) lies beyond ``cfg``'s workspace shrunk
    by ``margin`` (default ``cfg.object_margin``); 0 for the pusher (column ``pusher``)."""
    out = _beyond(cfg, centers, cfg.object_margin if margin is None else margin)
    out[:, pusher] = 0.0
    return out


def _beyond(cfg: RRTConfig, points: np.ndarray, margin: float) -> np.ndarray:
    """(...) how far (m, x and y summed) points (..., 2) lie beyond ``cfg``'s workspace shrunk by ``margin``."""
    lo, hi = shrunk_workspace(cfg, margin)
    return (np.clip(lo - points, 0, None) + np.clip(points - hi, 0, None)).sum(-1)


@dataclass
class PlanResult:
    """What a search returns.

    Attributes:
        solved: a node with cost 0 was found (else the path leads to the best node found).
        actions: (T, 2) pusher translations from the root; com_path: (T+1, m, 2) predicted centers along it;
        pusher_path: (T+1, 2) predicted pusher positions; states: the predicted states along the path.
        cost: the final node's cost; tree_size, expansions, seconds, expansions_per_second.
    """

    solved: bool
    actions: np.ndarray
    com_path: np.ndarray
    pusher_path: np.ndarray
    states: list
    cost: int
    tree_size: int
    expansions: int
    seconds: float
    labels: tuple[int, ...] = ()
    stats: dict = field(default_factory=dict)

    @property
    def expansions_per_second(self) -> float:
        return self.expansions / self.seconds if self.seconds > 0 else 0.0

    def summary(self) -> dict:
        return {'solved': self.solved, 'cost': self.cost, 'steps': len(self.actions), 'tree_size': self.tree_size,
                'expansions': self.expansions, 'seconds': self.seconds,
                'expansions_per_second': self.expansions_per_second, **self.stats}


class _DriftBaseline:
    """Each parent's zero-action child, stepped once per parent when first asked.

    Under the paper's update rule a cluster of boxes resting against each other moves in the model at every
    step, whatever the pusher does; a child whose border violation grows by no more than that drift is not
    pushing anything toward the border (``RRTConfig.border_drift``), and an object that moves no more than it
    does without an action is not being moved by the action (``RRTConfig.moving_margin``)."""

    def __init__(self, model, border_violation, enabled: bool) -> None:
        self.model, self.border_violation, self.enabled = model, border_violation, enabled
        self.steps = 0
        self._cache: dict = {}

    def _zero_child(self, state) -> tuple:
        """(state, the zero-action child's border violation (m), its centers (m, 2)). Cached by the state's
        identity; the entry holds the state, so its id is not reused (by a later state) while the plan runs."""
        key = id(state)
        if key not in self._cache:
            child = self.model.step_batch([state], torch.zeros(1, 2))[0]
            self.steps += 1
            com = child.com[:, :2].cpu().numpy()
            self._cache[key] = (state, float(self.border_violation(com[None])[0]), com)
        return self._cache[key]

    def explains(self, state, violation: float) -> bool:
        """Whether ``border_drift`` is on and the drift from ``state`` reaches ``violation`` (m)."""
        return self.enabled and violation <= self._zero_child(state)[1] + 1e-4

    def zero_action_centers(self, state) -> np.ndarray:
        """(m, 2) the centers one step from ``state`` without an action (whether or not border_drift is on)."""
        return self._zero_child(state)[2]


def _segment_distance(point: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance (m) from ``point`` (2,) to the segment a–b (2,)."""
    ab = b - a
    t = float(np.clip((point - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(a + t * ab - point))


@dataclass
class _PushRollout:
    """One greedy push sequence of :meth:`LatentRRT.push_rollouts`: the objects' order, their aim points,
    where it is (state, centers com (m, 2), border violation, ``chain_guard``'s carried shoves (m, 2)) and the
    branch it has grown."""

    STALL_STEPS = 20

    order: list[int]
    aims: dict
    state: object
    com: np.ndarray
    violation: float
    pos: int = 0
    alive: bool = True
    solved: bool = False
    requeued: int = 0
    best: float = np.inf
    stalled: int = 0
    current: int = -1
    carried: np.ndarray | None = None
    actions: list = field(default_factory=list)
    states: list = field(default_factory=list)
    coms: list = field(default_factory=list)
    costs: list = field(default_factory=list)
    dists: list = field(default_factory=list)
    violations: list = field(default_factory=list)

    def next_object(self, regions: dict) -> int | None:
        """The object to push next: the first in the order not yet in its region; objects that left their
        regions are queued again (twice at most). None: nothing left to push."""
        while self.pos < len(self.order) and regions[self.order[self.pos]].contains(self.com[self.order[self.pos]]):
            self.pos += 1
        if self.pos == len(self.order):
            again = [i for i in regions if not regions[i].contains(self.com[i])]
            if not again or self.requeued >= 2:
                return None
            self.order += again
            self.requeued += 1
        if self.order[self.pos] != self.current:     # a new object: its approach makes no progress at first
            self.current, self.stalled = self.order[self.pos], 0
        return self.order[self.pos]

    def extend(self, action, state, com, cost: int, dist: float, violation: float) -> None:
        """Append a step; a sequence that gets no nearer the goals for ``STALL_STEPS`` steps of pushing
        one object stops."""
        for seq, x in ((self.actions, action), (self.states, state), (self.coms, com), (self.costs, cost),
                       (self.dists, dist), (self.violations, violation)):
            seq.append(x)
        self.state, self.com, self.violation = state, com, violation
        if dist < self.best - 1e-3:
            self.best, self.stalled = dist, 0
        else:
            self.stalled += 1
            self.alive = self.stalled < self.STALL_STEPS


class GoalCost:
    """The sparse cost C_g on predicted centers: the number of goal objects outside their regions, plus
    a dense tie-breaker (the summed distance to the regions) used only to rank unsolved nodes."""

    def __init__(self, task: Task, labels: Sequence[int], label_names: Sequence[str]):
        self.task = task
        self.labels = tuple(labels)
        names = [label_names[k - 1] for k in labels]
        self.index = {name: names.index(name) for name in task.goals if name in names}
        self.missing = sorted(set(task.goals) - set(self.index))

    def __call__(self, com_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """com_xy (B, m, 2) → cost (B,) int, distance (B,) m."""
        centers = {name: com_xy[:, i] for name, i in self.index.items()}
        cost = self.task.costs(centers) if centers else np.full(len(com_xy), len(self.task.goals))
        dist = np.zeros(len(com_xy))
        for name, i in self.index.items():
            dist += self.task.goals[name].distance(com_xy[:, i])
        return cost, dist


class LatentRRT:
    """Algorithm 2 with batched expansions."""

    def __init__(self, model, task: Task, label_names: Sequence[str], cfg: RRTConfig | None = None):
        self.model = model
        self.task = task
        self.label_names = tuple(label_names)
        self.cfg = cfg or RRTConfig()
        self.rng = np.random.default_rng(self.cfg.seed)
        n = self.cfg.directions
        self._angles = np.arange(n) * (2 * np.pi / n) if n > 0 else None
        self._pushed_only_model = None                 # built on the first stuck search (stuck_pushed_only)

    # ----------------------------------------------------------------- sampling
    def _lo_hi(self, margin: float) -> tuple[np.ndarray, np.ndarray]:
        return shrunk_workspace(self.cfg, margin)

    def sample_targets(self, com: np.ndarray, costs: np.ndarray, n: int, pusher: int,
                       goal_cost: GoalCost, dists: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """n targets (n, m, 2) in CoM space, given the tree's centers com (N, m, 2), costs (N,) and
        distances to the goals (N,), and for each the index of the object it pushes toward its goal (n,)
        (-1: a uniform target)."""
        cfg, rng = self.cfg, self.rng
        N, m, _ = com.shape
        lo, hi = self._lo_hi(cfg.pusher_margin)
        targets = np.empty((n, m, 2))
        pushed = np.full(n, -1, np.int64)
        best = np.flatnonzero(costs == costs.min())
        if cfg.progress_quantile < 1.0 and len(best) > 1:
            near = dists[best]
            best = best[near <= np.quantile(near, cfg.progress_quantile)]
        for b in range(n):
            # a reference configuration: a low-cost node half of the time, else any node
            ref = com[rng.choice(best) if rng.random() < 0.5 else rng.integers(N)]
            g = ref.copy()
            outside = [i for name, i in goal_cost.index.items()
                       if not self.task.goals[name].contains(ref[i])]
            if outside and rng.random() < cfg.goal_bias:
                j = int(rng.choice(outside))
                region = self.task.goals[self.label_names[goal_cost.labels[j] - 1]]
                g[j] = rng.uniform((region.xmin, region.ymin), (region.xmax, region.ymax))
                away = ref[j] - g[j]
                away /= max(np.linalg.norm(away), 1e-6)
                angle = rng.normal(0.0, 0.35)
                rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
                g[pusher] = ref[j] + rot @ away * rng.uniform(*cfg.behind_distance)
                pushed[b] = j
            else:
                # Voronoi bias: every object anywhere in the workspace
                g = rng.uniform(*self._lo_hi(0.0), size=(m, 2))
            if rng.random() < cfg.uniform_pusher:
                g[pusher] = rng.uniform(lo, hi)
            targets[b] = g
        return targets, pushed

    def random_actions(self, pusher_xy: np.ndarray) -> np.ndarray:
        """(B, 2) random steps that keep each pusher (B, 2) inside the workspace minus the margin."""
        lo, hi = self._lo_hi(self.cfg.pusher_margin)
        B = len(pusher_xy)
        out = np.zeros((B, 2))
        for b in range(B):
            for _ in range(16):
                a = self.rng.choice(self._angles) if self._angles is not None else self.rng.uniform(0, 2 * np.pi)
                step = self.cfg.step * np.array([np.cos(a), np.sin(a)])
                if np.all(pusher_xy[b] + step >= lo) and np.all(pusher_xy[b] + step <= hi):
                    out[b] = step
                    break
            else:
                out[b] = np.clip(pusher_xy[b] + out[b], lo, hi) - pusher_xy[b]
        return out

    def steer_direction(self, node: np.ndarray, target: np.ndarray, j: int, pusher: int,
                        touch: float | None = None) -> np.ndarray:
        """The direction (2,) a steered action takes from a node's centers (m, 2) toward a target (m, 2).

        Without a pushed object (j < 0) it heads for the target's pusher position. With one, it pushes
        object j toward the target's position of j once the pusher is on the line behind the object
        (within ``align_tolerance``); behind it but off the line, it heads for a point on that line; on
        the goal side it heads for a point beside the approach point, straight if that way clears the
        object, else round the object (tangentially, moving out to the clearance distance). ``touch`` (m)
        is the center distance at which pusher and object j touch (their footprint radii, from the model);
        the approach point is then ``clearance`` beyond it, and so is the way round. Without it
        ``behind_distance`` is used.
        """
        p = node[pusher]
        if j < 0:
            return target[pusher] - p
        o = node[j]
        u = target[j] - o
        length = np.linalg.norm(u)
        if length < 1e-6:
            return target[pusher] - p
        u = u / length
        n = np.array([-u[1], u[0]])
        along, across = float((p - o) @ u), float((p - o) @ n)
        if touch is None:
            behind = clear = float(np.mean(self.cfg.behind_distance))
        else:
            behind, clear = touch + self.cfg.clearance, touch + self.cfg.clearance
        if along < -0.5 * behind and abs(across) < self.cfg.align_tolerance:
            return u                                        # aligned behind the object: push
        if along < -0.1 * behind and abs(across) < self.cfg.contact_tolerance:
            return (o + behind * u) - p                     # at its back, a little off: push toward the line
        if along < -0.5 * behind:
            return (o - behind * u) - p                     # behind, off the line: get onto it
        side = 1.0 if across >= 0 else -1.0
        waypoint = o - behind * u + side * 0.5 * clear * n      # beside the approach point, on the pusher's side
        if _segment_distance(o, p, waypoint) >= 0.9 * clear:
            return waypoint - p                             # clear of it: straight to behind
        r = p - o                                           # in front or beside: round it, at distance clear
        dist = max(float(np.linalg.norm(r)), 1e-9)
        tangent = np.array([-r[1], r[0]]) / dist
        if tangent @ u > 0 or (abs(tangent @ u) < 1e-9 and tangent @ n * side < 0):
            tangent = -tangent                              # the way that leads behind it
        return tangent + max(clear - dist, 0.0) / clear * r / dist

    def border_violations(self, centers: np.ndarray, pusher: int, margin: float | None = None) -> np.ndarray:
        """(B, m) how far (m, x and y summed) each object's center (B, m, 2) lies beyond the workspace shrunk
        by ``margin`` (default ``object_margin``); 0 for the pusher (column ``pusher``)."""
        return border_violations(self.cfg, centers, pusher, margin)

    def moving_toward_border(self, parent: np.ndarray, child: np.ndarray, pusher: int) -> np.ndarray:
        """(B,) whether a step from centers ``parent`` to ``child`` (B, m, 2) moves an object (by more than
        ``free_motion``) further beyond the workspace shrunk by ``object_margin + moving_margin``; all False
        when ``moving_margin`` is 0. The pusher is not an object here. (The search asks again with the
        parent's zero-action child as ``parent``: the model's drift of a resting box is not the action's.)"""
        if self.cfg.moving_margin <= 0:
            return np.zeros(len(child), bool)
        band = self.cfg.object_margin + self.cfg.moving_margin
        moved = np.linalg.norm(child - parent, axis=-1) > self.cfg.free_motion
        deeper = self.border_violations(child, pusher, band) > self.border_violations(parent, pusher, band) + 1e-4
        return (moved & deeper).any(-1)

    def _moves_into_band(self, parent_state, parent_com: np.ndarray, child_com: np.ndarray, pusher: int,
                         drift: _DriftBaseline | None) -> bool:
        """Whether ``moving_margin`` prunes the step from ``parent_state`` (centers parent_com (m, 2)) to a child
        with centers child_com (m, 2): it moves an object further into the band judged against the parent and,
        with ``drift``, against the parent's zero-action child too."""
        if self.cfg.moving_margin <= 0 or not self.moving_toward_border(parent_com[None], child_com[None], pusher)[0]:
            return False
        if drift is None:
            return True
        return bool(self.moving_toward_border(drift.zero_action_centers(parent_state)[None], child_com[None],
                                              pusher)[0])

    def goal_boxes(self, goal_cost: GoalCost, m: int) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) (m, 2) each object's goal region corners (the whole plane for objects without a goal)."""
        lo, hi = np.full((m, 2), -np.inf), np.full((m, 2), np.inf)
        for name, i in goal_cost.index.items():
            g = self.task.goals[name]
            lo[i], hi[i] = (g.xmin, g.ymin), (g.xmax, g.ymax)
        return lo, hi

    def chain_shove(self, parent: np.ndarray, child: np.ndarray, pusher: int, radii: np.ndarray | None,
                    carried: np.ndarray | None = None,
                    goals: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[bool, np.ndarray]:
        """``chain_guard`` and ``placed_guard`` on the step from centers ``parent`` to ``child`` (m, 2).

        A box the step moves (by more than ``free_motion``) that touches another box (their footprint radii,
        (m,), plus ``CHAIN_CONTACT_SLACK``) moves that one on by the part of its motion along their contact
        line the model did not predict it to make; ``carried`` (m, 2) sums these shoves along the path so far
        (None: none), as small steps of one long push each shove a little. ``chain_guard`` prunes the step
        when a box outside the border band at the parent (its center plus what it carried) would lie in the
        band; ``placed_guard`` when a box in its goal region at the parent (so counted) and at the child, as
        the model predicts it, would lie outside it (``goals``: :meth:`goal_boxes`; None: not checked).

        Returns: (pruned, the child's carried shoves (m, 2)); never pruned when both guards are off or the
        model gives no footprints.
        """
        if carried is None:
            carried = np.zeros_like(parent)
        cfg = self.cfg
        if not (cfg.chain_guard or cfg.placed_guard) or radii is None:
            return False, carried
        motion = child - parent
        moved = np.linalg.norm(motion, axis=1) > cfg.free_motion
        moved[pusher] = False
        if not moved.any():
            return False, carried
        carry = carried.copy()
        outside = _beyond(cfg, parent + carried, cfg.object_margin) <= 0
        outside[pusher] = False
        for a in np.flatnonzero(moved):
            offset = child - child[a]
            dist = np.linalg.norm(offset, axis=1)
            touching = (dist < radii[a] + radii + CHAIN_CONTACT_SLACK) & (dist > 1e-9)
            touching[[a, pusher]] = False
            for b in np.flatnonzero(touching):
                normal = offset[b] / dist[b]
                if motion[a] @ normal > 0:                  # a moves into b (not away, not b into a)
                    carry[b] += max(0.0, float((motion[a] - motion[b]) @ normal)) * normal
        # the model's own prediction is the border rules' and the cost's to judge: only boxes the guard moved on
        shoved = np.abs(carry).sum(1) > 0
        pruned = cfg.chain_guard and bool(
            (shoved & outside & (_beyond(cfg, child + carry, cfg.object_margin) > 1e-4)).any())
        if cfg.placed_guard and goals is not None and not pruned:
            lo, hi = goals

            def placed(xy: np.ndarray) -> np.ndarray:
                return ((xy >= lo) & (xy <= hi)).all(1)

            pruned = bool((shoved & placed(parent + carried) & placed(child) & ~placed(child + carry)).any())
        return pruned, carry

    def _border_allowance(self, root_violation: float) -> float:
        """The summed border violation (m) any node may have, given the root's: 0 when the root has none or
        there is no slack (then only the parent's counts), else the root's plus ``border_slack``."""
        slack = self.cfg.border_slack
        return root_violation + slack if root_violation > 0 and slack > 0 else 0.0

    @staticmethod
    def _toward_border(violation: float, parent_violation: float, allowance: float = 0.0) -> bool:
        """Whether a child with this border violation (m) pushes objects (further) toward the border: more
        than its parent's and than the ``allowance`` (:meth:`_border_allowance`)."""
        return violation > max(parent_violation, allowance) + 1e-4

    def _step_along(self, direction: np.ndarray) -> np.ndarray | None:
        """(2,) a move of at most ``step`` along ``direction`` (2,); None if it has no direction."""
        norm = np.linalg.norm(direction)
        return direction / norm * min(self.cfg.step, norm) if norm >= 1e-6 else None

    def steer_actions(self, actions: np.ndarray, node_com: np.ndarray, targets: np.ndarray, pushed: np.ndarray,
                      pusher: int, radii: np.ndarray | None = None) -> np.ndarray:
        """Replace, with probability ``steer``, a random action (B, 2) by a ``step``-long one along
        :meth:`steer_direction` (node_com, targets (B, m, 2), pushed (B,)) that keeps the pusher inside;
        radii (m,): footprint radii from the model, if it has them."""
        lo, hi = self._lo_hi(self.cfg.pusher_margin)
        out = actions.copy()
        for b in np.flatnonzero(self.rng.random(len(actions)) < self.cfg.steer):
            j = int(pushed[b])
            touch = float(radii[j] + radii[pusher]) if radii is not None and j >= 0 else None
            step = self._step_along(self.steer_direction(node_com[b], targets[b], j, pusher, touch))
            if step is None:
                continue
            p = node_com[b, pusher]
            if np.all(p + step >= lo) and np.all(p + step <= hi):
                out[b] = step
        return out

    def _aim(self, region, xy: np.ndarray, kind: int) -> np.ndarray:
        """(2,) where a push rollout aims an object now at xy (2,): the region's center (kind 0), the
        region's point nearest to it, 1 cm inside (kind 1: the shortest push), else a jittered point."""
        if kind == 0:
            return region.center
        if kind == 1:
            inset = np.minimum(0.01, region.size / 2 - 1e-3)
            lo, hi = np.array([region.xmin, region.ymin]), np.array([region.xmax, region.ymax])
            return np.clip(xy, lo + inset, hi - inset)
        return region.center + self.rng.uniform(-0.3, 0.3, 2) * region.size

    def detour_point(self, com: np.ndarray, j: int, aim: np.ndarray, pusher: int, radii: np.ndarray) -> np.ndarray:
        """(2,) where to take object ``j`` next on its way to ``aim`` (2,), centers com (m, 2), footprint radii
        (m,): ``aim`` itself, or, when another object lies across the straight line to it (its center nearer the
        line than the two radii plus ``clearance``, between j and the aim), the point sideways of j, away from
        the first such object, whose line parallel to the old one passes it at the two radii plus twice the
        clearance. Asked again at every step, the way bends round the object in an arc; the two margins differ
        so that a line just cleared is not blocked again. (A point beside the object itself would have j cut
        the corner into it.)"""
        p = com[j]
        length = float(np.linalg.norm(aim - p))
        if length < 1e-6:
            return aim
        u = (aim - p) / length
        normal = np.array([-u[1], u[0]])
        first = None
        for k in range(len(com)):
            if k in (j, pusher):
                continue
            along, across = float((com[k] - p) @ u), float((com[k] - p) @ normal)
            if 0.0 < along < length and abs(across) < radii[j] + radii[k] + self.cfg.clearance and \
                    (first is None or along < first[0]):
                first = (along, k, across)
        if first is None:
            return aim
        _, k, across = first
        side = -1.0 if across > 0 else 1.0
        return p + side * normal * (float(radii[j] + radii[k] + 2 * self.cfg.clearance) - abs(across))

    def push_rollouts(self, root, goal_cost: GoalCost, radii: np.ndarray | None, border_violation, budget: int,
                      deadline: float = np.inf, drift: _DriftBaseline | None = None):
        """Greedy push sequences rolled out in the model from ``root``, for seeding the tree.

        Each of ``push_rollouts`` variants takes the objects outside their regions in one order (all
        orders are tried before any repeats) and pushes each toward an aim point in its region (the
        center, then the nearest point, then jittered points; with ``push_detour`` round an object in the
        way, :meth:`detour_point`) with :meth:`steer_direction`: round the
        object, onto the line behind it, through it, until the model has it in its region; an object
        knocked out of its region on the way is taken again at the end. A variant stops when it solves
        the task, pushes an object toward the border, makes no progress for 20 steps on one object or
        leaves the pusher no move. All live variants step in one batched model call, for at most
        ``push_rollout_steps`` steps per object to push, within ``budget`` expansions and until
        ``deadline`` (``time.monotonic()``); ``drift``: the border rule's drift baseline, if any.

        Returns: the branch of the variant that solved the task in the fewest steps, else of the one that
        ended nearest the goals — (actions (T, 2), states (T), centers (T, m, 2), costs (T), dists (T),
        border violations (T)) — or None if there is nothing to push; and the expansions spent.
        """
        cfg, rng = self.cfg, self.rng
        pusher = int(root.pusher)
        root_com = root.com[:, :2].cpu().numpy()
        regions = {i: self.task.goals[name] for name, i in goal_cost.index.items()}
        outside = [i for i, g in regions.items() if not g.contains(root_com[i])]
        if not outside or cfg.push_rollouts == 0:
            return None, 0
        goals = self.goal_boxes(goal_cost, len(root_com))
        orders = list(itertools.permutations(outside))
        rng.shuffle(orders)
        root_violation = float(border_violation(root_com[None])[0])
        allowance = self._border_allowance(root_violation)
        rollouts = []
        for v in range(cfg.push_rollouts):
            aims = {i: self._aim(g, root_com[i], v // len(orders)) for i, g in regions.items()}
            rollouts.append(_PushRollout(list(orders[v % len(orders)]), aims, root, root_com, root_violation))
        lo, hi = self._lo_hi(cfg.pusher_margin)
        expansions = 0
        for _ in range(cfg.push_rollout_steps * len(outside)):
            live, acts = [], []
            for r in rollouts:
                j = r.next_object(regions) if r.alive else None
                if j is None:
                    r.alive = False
                    continue
                target = r.com.copy()
                target[j] = self.detour_point(r.com, j, r.aims[j], pusher, radii) \
                    if cfg.push_detour and radii is not None else r.aims[j]
                touch = float(radii[j] + radii[pusher]) if radii is not None else None
                d = self.steer_direction(r.com, target, j, pusher, touch)
                step = self._step_along(d)
                step = np.clip(r.com[pusher] + (d if step is None else step), lo, hi) - r.com[pusher]
                if np.linalg.norm(step) < 1e-3:
                    r.alive = False
                    continue
                live.append(r)
                acts.append(step)
            if not live or expansions + len(live) > budget or time.monotonic() > deadline:
                break
            children = self.model.step_batch([r.state for r in live],
                                             torch.as_tensor(np.stack(acts), dtype=torch.float32))
            expansions += len(live)
            child_com = np.stack([c.com[:, :2].cpu().numpy() for c in children])
            cost, dist = goal_cost(child_com)
            violation = border_violation(child_com)
            for n, r in enumerate(live):
                shoved, carried = self.chain_shove(r.com, child_com[n], pusher, radii, r.carried, goals)
                if shoved or self._moves_into_band(r.state, r.com, child_com[n], pusher, drift) or \
                        (self._toward_border(violation[n], r.violation, allowance) and
                         not (drift is not None and drift.explains(r.state, violation[n]))):
                    r.alive = False
                    continue
                r.carried = carried
                r.extend(acts[n], children[n], child_com[n], int(cost[n]), float(dist[n]), float(violation[n]))
                if cost[n] == 0 and not goal_cost.missing:
                    r.solved, r.alive = True, False
            if any(r.solved for r in rollouts):
                break
        tried = [r for r in rollouts if r.actions]
        if not tried:
            return None, expansions
        best = min(tried, key=lambda r: (not r.solved, r.costs[-1], r.dists[-1], len(r.actions)))
        return (np.stack(best.actions), best.states, np.stack(best.coms), np.asarray(best.costs),
                np.asarray(best.dists), np.asarray(best.violations)), expansions

    def shortcut(self, states: list, actions: np.ndarray, com_path: np.ndarray, pusher: int):
        """Straighten a path's free-space pusher moves (path smoothing).

        A run of steps in which no object moves (by the model's own predictions) only carries the pusher
        from one place to another; it is replaced by straight steps of at most ``step`` when the model,
        rolled out along them from the run's first state, confirms that no object moves either. A run
        that fails is split at its middle node and its halves are tried in the next round. States after
        a shortened run are the original ones: the objects did not move and the pusher ends where it did.

        Args: states (T+1), actions (T, 2), com_path (T+1, m, 2) of the searched path.
        Returns: (states, actions, com_path) of the shortened path, and the number of steps saved.
        """
        cfg = self.cfg
        T = len(actions)
        if T < 2:
            return states, actions, com_path, 0
        objects = np.arange(com_path.shape[1]) != pusher
        moved = np.linalg.norm(com_path[1:, objects] - com_path[:-1, objects], axis=-1).max(-1) \
            if objects.any() else np.zeros(T)
        free = moved < cfg.free_motion
        runs, t = [], 0                                   # maximal free runs [a, b) of steps
        while t < T:
            if free[t]:
                a = t
                while t < T and free[t]:
                    t += 1
                runs.append((a, t))
            else:
                t += 1
        replacements: dict[int, tuple[int, list, np.ndarray, np.ndarray]] = {}
        pending = [r for r in runs if r[1] - r[0] >= 2]
        while pending:
            plans = []
            for a, b in pending:
                delta = com_path[b, pusher] - com_path[a, pusher]
                k = max(1, int(np.ceil(np.linalg.norm(delta) / cfg.step - 1e-9)))
                if k < b - a:
                    plans.append((a, b, np.repeat((delta / k)[None], k, axis=0)))
            if not plans:
                break
            rolled = [[states[a]] for a, _, _ in plans]
            for h in range(max(len(acts) for _, _, acts in plans)):
                live = [i for i, (_, _, acts) in enumerate(plans) if h < len(acts)]
                children = self.model.step_batch([rolled[i][-1] for i in live],
                                                 torch.as_tensor(np.stack([plans[i][2][h] for i in live]),
                                                                 dtype=torch.float32))
                for i, c in zip(live, children, strict=True):
                    rolled[i].append(c)
            pending = []
            for (a, b, acts), seq in zip(plans, rolled, strict=True):
                com = np.stack([x.com[:, :2].cpu().numpy() for x in seq])
                drift = np.linalg.norm(com[:, objects] - com_path[a, objects], axis=-1).max() if objects.any() else 0.0
                if drift < cfg.free_motion:
                    replacements[a] = (b, seq[1:-1], acts, com)
                elif b - a >= 4:
                    c = (a + b) // 2
                    pending += [(a, c), (c, b)]
        if not replacements:
            return states, actions, com_path, 0
        new_states, new_actions, new_com, t = [states[0]], [], [com_path[0]], 0
        while t < T:
            if t in replacements:
                b, inner, acts, com = replacements[t]
                new_states += [*inner, states[b]]
                new_actions += list(acts)
                new_com += [*com[1:-1], com_path[b]]
                t = b
            else:
                new_states.append(states[t + 1])
                new_actions.append(actions[t])
                new_com.append(com_path[t + 1])
                t += 1
        return new_states, np.stack(new_actions), np.stack(new_com), T - len(new_actions)

    # ----------------------------------------------------------------- search
    def plan(self, root, seed_actions: np.ndarray | None = None) -> PlanResult:
        """Grow the tree from ``root`` until the goal cost is 0 or a budget runs out.

        ``seed_actions`` (T, 2), e.g. the unexecuted rest of the previous plan, are rolled out from the
        root first and their states become a branch of the tree (plan reuse on replanning, as in
        execution-extended RRT): if the model says they still solve the task, the search is over at
        once; otherwise the search grows on from the branch as from any other node. The branch stops
        where a step would push an object toward the border.

        With ``stuck_pushed_only``, a search that stops stuck at its root is run again, with its full
        budgets, on the same model under the ``pushed_only`` rule (``stats['stuck_fallback']``)."""
        result = self._search(root, seed_actions)
        with_dynamics = getattr(self.model, 'with_dynamics', None)
        if not (result.stats['stuck'] and self.cfg.stuck_pushed_only and with_dynamics is not None):
            return result
        if self._pushed_only_model is None:
            self._pushed_only_model = with_dynamics(pushed_only=True)
        model, self.model = self.model, self._pushed_only_model
        try:
            again = self._search(root, seed_actions)
        finally:
            self.model = model
        again.stats['stuck_fallback'] = True
        again.stats['stuck_first'] = {'expansions': result.expansions, 'seconds': result.seconds}
        return again

    def _search(self, root, seed_actions: np.ndarray | None) -> PlanResult:
        """One LS-RRT search from ``root`` with ``self.model`` (``plan``)."""
        cfg = self.cfg
        t0 = time.monotonic()
        labels = tuple(int(k) for k in root.labels.tolist())
        goal_cost = GoalCost(self.task, labels, self.label_names)
        pusher = int(root.pusher)
        cap = cfg.max_samples + cfg.batch
        m = len(labels)
        com = np.zeros((cap, m, 2))
        carried = np.zeros((cap, m, 2))        # chain_guard's shoves the model did not predict, summed from the root
        parent = np.full(cap, -1, np.int64)
        actions = np.zeros((cap, 2))
        costs = np.zeros(cap, np.int64)
        dists = np.zeros(cap)
        depth = np.zeros(cap, np.int64)
        states = [root]
        com[0] = root.com[:, :2].cpu().numpy()
        c0, d0 = goal_cost(com[:1])
        costs[0], dists[0] = c0[0], d0[0]
        N, expansions, pruned = 1, 0, 0
        solved_at = 0 if costs[0] == 0 and not goal_cost.missing else -1
        weights = np.ones(m)
        weights[pusher] = cfg.pusher_weight
        # footprints from the model's occupancy at the root (objects keep their shape when pushed)
        footprints = getattr(self.model, 'footprint_radii', None)
        uses_footprints = cfg.steer > 0 or cfg.push_rollouts > 0 or cfg.chain_guard or cfg.placed_guard
        goals = self.goal_boxes(goal_cost, m)
        radii = footprints(root) if footprints is not None and uses_footprints else None

        def border_violation(c: np.ndarray) -> np.ndarray:
            """(B,) summed distance (m) of the objects' centers (B, m, 2) beyond the inner workspace."""
            return self.border_violations(c, pusher).sum(1)

        violation = np.zeros(cap)
        violation[0] = border_violation(com[:1])[0]
        allowance = self._border_allowance(float(violation[0]))
        drift = _DriftBaseline(self.model, border_violation, cfg.border_drift)

        def add(state, c: np.ndarray, cost: int, dist: float, v: float, par: int, act: np.ndarray) -> bool:
            """Insert a child (its centers c (m, 2), cost, distance, border violation v) of node ``par``; a
            child that pushes an object (further) toward the border is pruned (False), and with
            ``moving_margin`` one that moves an object further into that band; one whose parent is already
            there (the observation) may still move it back."""
            nonlocal N, solved_at
            if self._toward_border(v, violation[par], allowance) and not drift.explains(states[par], v):
                return False
            if self._moves_into_band(states[par], com[par], c, pusher, drift):
                return False
            shoved, carried[N] = self.chain_shove(com[par], c, pusher, radii, carried[par], goals)
            if shoved:
                return False
            violation[N], com[N], parent[N], actions[N], depth[N] = v, c, par, act, depth[par] + 1
            costs[N], dists[N] = cost, dist
            states.append(state)
            if cost == 0 and not goal_cost.missing and solved_at < 0:
                solved_at = N
            N += 1
            return True

        seeded = rolled = 0
        if seed_actions is not None and solved_at < 0:
            for act in np.asarray(seed_actions, np.float64)[:cfg.max_samples - 1]:
                child = self.model.step_batch([states[N - 1]], torch.as_tensor(act[None], dtype=torch.float32))[0]
                expansions += 1
                c = child.com[None, :, :2].cpu().numpy()
                cost, dist = goal_cost(c)
                if not add(child, c[0], cost[0], dist[0], border_violation(c)[0], N - 1, act):
                    break
                seeded += 1
                if solved_at >= 0:
                    break
        if cfg.push_rollouts > 0 and solved_at < 0 and cfg.node_selection == 'nearest':
            branch, spent = self.push_rollouts(root, goal_cost, radii, border_violation, cfg.max_samples - N,
                                               t0 + cfg.max_seconds, drift)
            expansions += spent
            if branch is not None:
                par = 0
                for act, st, c, cost, dist, v in zip(*branch, strict=True):
                    if not add(st, c, cost, dist, v, par, act):
                        break
                    par = N - 1
                    rolled += 1
        stuck = False
        while solved_at < 0 and cfg.max_samples > N and time.monotonic() - t0 < cfg.max_seconds:
            if N == 1 and 0 < cfg.stuck_expansions <= pruned:
                stuck = True                       # every child so far was pruned: the tree cannot grow
                break
            B = min(cfg.batch, cfg.max_samples - N)
            if cfg.node_selection == 'nearest':
                targets, pushed = self.sample_targets(com[:N], costs[:N], B, pusher, goal_cost, dists[:N])
                d = (((com[None, :N] - targets[:, None]) ** 2).sum(-1) * weights).sum(-1)   # (B, N)
                chosen = d.argmin(1)
            else:
                chosen = self.rng.integers(N, size=B)
            acts = self.random_actions(com[chosen, pusher])
            if cfg.steer > 0 and cfg.node_selection == 'nearest':
                acts = self.steer_actions(acts, com[chosen], targets, pushed, pusher, radii)
            children = self.model.step_batch([states[i] for i in chosen], torch.as_tensor(acts, dtype=torch.float32))
            expansions += B
            child_com = np.stack([c.com[:, :2].cpu().numpy() for c in children])
            child_cost, child_dist = goal_cost(child_com)
            child_violation = border_violation(child_com)
            for b in range(B):
                if not add(children[b], child_com[b], child_cost[b], child_dist[b], child_violation[b], chosen[b],
                           acts[b]):
                    pruned += 1
        expansions += drift.steps
        seconds = time.monotonic() - t0
        end = solved_at if solved_at >= 0 else \
            int(np.lexsort((dists[:N] + cfg.step_cost * depth[:N], costs[:N]))[0])
        path = []
        i = end
        while i >= 0:
            path.append(i)
            i = parent[i]
        path.reverse()
        plan_states, plan_actions, plan_com, saved = [states[i] for i in path], actions[path[1:]], com[path], 0
        if cfg.shortcut:                 # a solution's path, or the path to the best node when unsolved
            plan_states, plan_actions, plan_com, saved = self.shortcut(plan_states, plan_actions, plan_com, pusher)
        stats = {'pruned': pruned, 'min_cost': int(costs[:N].min()), 'missing_goal_objects': goal_cost.missing,
                 'seeded_steps': seeded, 'rollout_branch_steps': rolled,
                 'solved_by_push_rollout': bool(seeded < solved_at <= seeded + rolled),
                 'solved_by_seed': bool(0 < solved_at <= seeded),
                 'shortcut_steps': saved, 'stuck': stuck, 'drift_steps': drift.steps,
                 'seconds_total': time.monotonic() - t0}
        return PlanResult(solved_at >= 0, plan_actions, plan_com, plan_com[:, pusher], plan_states,
                          int(costs[end]), N, expansions, seconds, labels, stats)
