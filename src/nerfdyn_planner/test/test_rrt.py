"""LS-RRT and MPC on a toy analytic pushing model with a known solution."""

from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import pairwise

import numpy as np
import pytest
import torch

from nerfdyn_planner.mpc import MPCConfig, MPCController
from nerfdyn_planner.rrt import GoalCost, LatentRRT, RRTConfig
from nerfdyn_planner.tasks import GoalRegion, Task

NAMES = ('red', 'blue', 'yellow')          # label 1 = pusher, 2, 3 = discs


@dataclass
class ToyState:
    com: torch.Tensor          # (m, 3)
    labels: torch.Tensor       # (m,)
    pusher: int = 0


class ToyPushModel:
    """Discs of radius ``r`` on a plane; the pusher (radius ``rp``) shoves a disc it overlaps so that
    they just touch, along the line of centers. Quasi-static, no disc–disc contact."""

    def __init__(self, r: float = 0.025, rp: float = 0.015):
        self.r, self.rp = r, rp
        self.calls = 0

    def step_batch(self, states, actions):
        self.calls += 1
        out = []
        for s, a in zip(states, actions, strict=True):
            com = s.com.clone()
            com[s.pusher, :2] += a
            p = com[s.pusher, :2]
            for i in range(len(com)):
                if i == s.pusher:
                    continue
                d = com[i, :2] - p
                dist = float(d.norm())
                touch = self.r + self.rp
                if dist < touch:
                    direction = d / max(dist, 1e-9) if dist > 1e-9 else a / a.norm()
                    com[i, :2] = p + direction * touch
            out.append(ToyState(com, s.labels, s.pusher))
        return out


def _state(pusher_xy, *objects) -> ToyState:
    com = torch.tensor([[*pusher_xy, 0.045], *[[*o, 0.025] for o in objects]], dtype=torch.float32)
    return ToyState(com, torch.arange(1, len(com) + 1))


def _one_object_task() -> Task:
    return Task({'blue': GoalRegion('blue', 0.08, -0.05, 0.17, 0.05)})


def test_goal_cost_counts_objects_outside():
    task = Task({'blue': GoalRegion('blue', 0.0, 0.0, 0.1, 0.1), 'yellow': GoalRegion('yellow', -0.1, -0.1, 0.0, 0.0)})
    gc = GoalCost(task, (1, 2, 3), NAMES)
    com = np.array([[[0.0, 0.0], [0.05, 0.05], [-0.05, -0.05]], [[0.0, 0.0], [0.15, 0.05], [-0.05, -0.05]]])
    cost, dist = gc(com)
    assert cost.tolist() == [0, 1] and dist[0] == 0 and dist[1] == pytest.approx(0.05)


def test_rrt_finds_known_one_object_solution():
    """The disc at x = -0.04 must go to x >= 0.08: at least 5 pushes of 2 cm from behind it."""
    model = ToyPushModel()
    root = _state((-0.12, 0.0), (-0.04, 0.0))
    result = LatentRRT(model, _one_object_task(), NAMES, RRTConfig(max_samples=4000, max_seconds=30, seed=0)).plan(root)
    assert result.solved and result.cost == 0
    assert len(result.actions) >= 5
    # replaying the plan in the model reaches the goal and reproduces the stored path
    s = root
    for a, expected in zip(result.actions, result.com_path[1:], strict=True):
        s = model.step_batch([s], torch.as_tensor(a[None], dtype=torch.float32))[0]
        assert np.allclose(s.com[:, :2].numpy(), expected, atol=1e-6)
    assert _one_object_task().solved({'blue': s.com[1, :2].numpy()})
    assert np.all(np.linalg.norm(result.actions, axis=1) <= 0.02 + 1e-6)
    assert result.expansions_per_second > 0 and result.tree_size <= 4000 + 16


def test_rrt_keeps_pusher_inside_workspace_and_respects_budget():
    model = ToyPushModel()
    root = _state((-0.17, -0.17), (0.1, 0.1))
    task = Task({'blue': GoalRegion('blue', -0.17, 0.1, -0.1, 0.17)})
    result = LatentRRT(model, task, NAMES, RRTConfig(max_samples=200, seed=3)).plan(root)
    assert result.tree_size <= 200
    assert not result.solved or result.cost == 0
    assert np.all(np.abs(result.pusher_path) <= 0.2 - 0.02 + 1e-6)


def test_control_tree_needs_more_samples_than_rrt():
    model = ToyPushModel()
    root = _state((-0.12, 0.0), (-0.04, 0.0))
    sizes = {}
    for selection in ('nearest', 'random'):
        runs = [LatentRRT(model, _one_object_task(), NAMES, RRTConfig(max_samples=3000, node_selection=selection,
                                                                        seed=s)).plan(root) for s in range(3)]
        sizes[selection] = np.median([r.tree_size if r.solved else 3000 for r in runs])
    assert sizes['nearest'] < sizes['random']


def test_progress_quantile_draws_reference_nodes_from_the_best_progress():
    """100 nodes of equal cost: yellow sits in its goal at a position that names the node, blue is outside
    at a distance that grows with the node. Goal-biased targets keep the reference node's yellow, so
    they show which nodes were drawn: with a 10 % quantile, the low-cost half are the 10 closest."""
    task = Task({'blue': GoalRegion('blue', 0.1, 0.1, 0.18, 0.18),
                 'yellow': GoalRegion('yellow', -0.2, -0.2, 0.2, 0.0)})
    gc = GoalCost(task, (1, 2, 3), NAMES)
    N = 100
    com = np.zeros((N, 3, 2))
    com[:, 1] = np.stack([np.linspace(0.08, -0.1, N), np.full(N, 0.05)], 1)       # blue, farther with i
    com[:, 2] = np.stack([np.linspace(-0.1, 0.1, N), np.full(N, -0.1)], 1)        # yellow: x names the node
    costs, dists = gc(com)
    assert np.all(costs == 1) and np.all(np.diff(dists) > 0)

    def drawn(quantile):
        rrt = LatentRRT(None, task, NAMES, RRTConfig(goal_bias=1.0, uniform_pusher=0.0, progress_quantile=quantile))
        targets, pushed = rrt.sample_targets(com, costs, 400, 0, gc, dists)
        assert np.all(pushed == 1)
        return np.abs(targets[:, None, 2, 0] - com[None, :, 2, 0]).argmin(1)

    greedy, uniform = drawn(0.1), drawn(1.0)
    assert 0.45 < np.mean(greedy < 10) < 0.65                 # half the draws: the 10 closest (+ any node's 10 %)
    assert np.mean(uniform < 10) < 0.2
    with pytest.raises(ValueError, match='progress_quantile'):
        RRTConfig(progress_quantile=0.0)


def test_two_objects_solved():
    model = ToyPushModel()
    root = _state((0.0, -0.15), (-0.05, -0.05), (0.06, -0.04))
    task = Task({'blue': GoalRegion('blue', -0.17, 0.07, -0.07, 0.17),
                 'yellow': GoalRegion('yellow', 0.07, 0.07, 0.17, 0.17)})
    result = LatentRRT(model, task, NAMES, RRTConfig(max_samples=8000, max_seconds=60, seed=1)).plan(root)
    assert result.solved


def test_mpc_closes_the_loop_on_the_toy_world():
    """The world is the toy model plus a small systematic drift the planner does not know about."""
    model = ToyPushModel()
    world = ToyPushModel(r=0.026)
    task = _one_object_task()
    mpc = MPCController(model, task, NAMES, RRTConfig(max_samples=4000, max_seconds=30, seed=0),
                        MPCConfig(candidates=8))
    s = _state((-0.12, 0.0), (-0.04, 0.0))
    for _ in range(60):
        d = mpc.step(s)
        if d.status == 'done':
            break
        assert d.action is not None and np.linalg.norm(d.action) <= 0.02 + 1e-6
        s = world.step_batch([s], torch.as_tensor(d.action[None], dtype=torch.float32))[0]
    assert d.status == 'done'
    assert mpc.replans >= 1


def test_seeded_plan_is_kept_when_it_still_solves_and_grown_on_when_not():
    """Plan reuse: a seed that reaches the goal in the model is the plan, with no search; one that falls
    short becomes a branch the search continues from, so it needs fewer new nodes than a fresh tree."""
    model = ToyPushModel()
    root = _state((-0.10, 0.0), (-0.04, 0.0))
    cfg = RRTConfig(max_samples=4000, max_seconds=30, seed=0, shortcut=False, push_rollouts=0)   # the search itself
    push = np.tile([0.02, 0.0], (10, 1))                       # straight through the disc into the region
    kept = LatentRRT(model, _one_object_task(), NAMES, cfg).plan(root, seed_actions=push)
    assert kept.solved and kept.stats['solved_by_seed']
    assert kept.expansions == kept.stats['seeded_steps'] == len(kept.actions) <= 10
    assert np.allclose(kept.actions, push[:len(kept.actions)])
    short = LatentRRT(model, _one_object_task(), NAMES, cfg).plan(root, seed_actions=push[:5])
    assert short.solved and not short.stats['solved_by_seed'] and short.stats['seeded_steps'] == 5
    fresh = [LatentRRT(model, _one_object_task(), NAMES, replace(cfg, seed=s)).plan(root) for s in range(3)]
    seeded = [LatentRRT(model, _one_object_task(), NAMES, replace(cfg, seed=s)).plan(root, seed_actions=push[:5])
              for s in range(3)]
    assert np.median([r.tree_size for r in seeded]) < np.median([r.tree_size for r in fresh])


def test_mpc_replans_from_the_rest_of_its_plan():
    """After a deviation the controller's new search starts from the old plan's unexecuted actions."""
    model = ToyPushModel()
    mpc = MPCController(model, _one_object_task(), NAMES, RRTConfig(max_samples=4000, max_seconds=30, seed=0),
                        MPCConfig(candidates=1, replan_threshold=0.01))
    s = _state((-0.10, 0.0), (-0.04, 0.0))
    d = mpc.step(s)
    assert d.status == 'replanned' and mpc.plans[-1]['seeded_steps'] == 0
    s = model.step_batch([s], torch.as_tensor(d.action[None], dtype=torch.float32))[0]
    s.com[1, 1] += 0.02                                        # the disc slid sideways: the plan is off
    d = mpc.step(s)
    assert d.status == 'replanned' and mpc.plans[-1]['seeded_steps'] > 0


def test_only_goal_objects_off_the_plan_make_the_controller_replan():
    """Blue is the task's only goal: yellow (no goal) nudged 5 cm off the plan is no reason to replan,
    blue 2 cm off is."""
    model = ToyPushModel()
    mpc = MPCController(model, _one_object_task(), NAMES, RRTConfig(max_samples=4000, max_seconds=30, seed=0),
                        MPCConfig(candidates=1, replan_threshold=0.01))
    s = _state((-0.10, 0.0), (-0.04, 0.0), (0.0, 0.12))
    d = mpc.step(s)
    assert d.status == 'replanned'
    s = model.step_batch([s], torch.as_tensor(d.action[None], dtype=torch.float32))[0]
    s.com[2, 0] += 0.05                                        # the bystander moved
    d = mpc.step(s)
    assert d.status == 'executing' and mpc.replans == 1
    s = model.step_batch([s], torch.as_tensor(d.action[None], dtype=torch.float32))[0]
    s.com[1, 1] += 0.02                                        # the goal object slid sideways
    assert mpc.step(s).status == 'replanned' and mpc.replans == 2


class _ToySession:
    """ToyPushModel with an ``encode_observation`` that reads the state off a fake observation."""

    def __init__(self):
        self.model = ToyPushModel()

    def encode_observation(self, obs):
        if obs.state is None:
            raise ValueError('no object is visible in the observation')
        return obs.state

    def step_batch(self, states, actions):
        return self.model.step_batch(states, actions)


@dataclass
class _Obs:
    state: ToyState | None
    stamp_ns: int = 0


def test_session_commands_pass_the_envelope_and_stale_ones_do_not():
    from nerfdyn_planner.session import PlanningSession, shrink_goals

    task = _one_object_task()
    small = shrink_goals(task, 0.01)
    assert small.goals['blue'].xmin == pytest.approx(0.09) and small.goals['blue'].xmax == pytest.approx(0.16)
    session = PlanningSession(_ToySession(), task, NAMES, RRTConfig(max_samples=3000, seed=0))
    s = _state((-0.12, 0.0), (-0.04, 0.0))
    first = session.cycle(_Obs(s), now_s=10.0, observation_stamp_s=10.0)
    assert first.command is None and first.reason == 'no_reference'     # no measured pusher position yet
    session.set_pusher_position([-0.12, 0.0, 0.045])
    res = session.cycle(_Obs(s), now_s=10.0, observation_stamp_s=10.0)
    assert res.command is not None and res.status in ('replanned', 'executing')
    assert np.linalg.norm(res.command[:2] - [-0.12, 0.0]) <= 0.02 + 1e-9 and res.command[2] == pytest.approx(0.045)
    stale = session.cycle(_Obs(s), now_s=20.0, observation_stamp_s=10.0)
    assert stale.command is None and stale.reason == 'stale_observation'
    assert session.cycle(_Obs(None), now_s=20.0).status == 'encode_failed'
    assert session.summary()['envelope']['stale_observation'] == 1


def test_session_holds_a_box_that_is_in_already_while_another_is_out():
    """Blue is 1 cm inside its region (less than goal_margin, more than hold_margin): the session plans
    only yellow's push and leaves blue where it is. Once yellow is 1 cm inside too, nothing is held: the
    regions are shrunk by goal_margin again and the task is done only when both are that far in. With
    hold_margin = goal_margin blue counts as outside from the start and the plan pushes it deeper."""
    from nerfdyn_planner.session import PlanningSession

    task = Task({'blue': GoalRegion('blue', 0.08, -0.05, 0.17, 0.05),
                 'yellow': GoalRegion('yellow', -0.17, -0.17, -0.08, -0.08)})
    s = _state((-0.12, 0.05), (0.16, 0.0), (-0.04, -0.04))           # blue 1 cm inside its region's right side

    def first_plan(**margins):
        session = PlanningSession(_ToySession(), task, NAMES, RRTConfig(max_samples=3000, seed=0), **margins)
        session.set_pusher_position([-0.12, 0.05, 0.045])
        res = session.cycle(_Obs(s), now_s=10.0, observation_stamp_s=10.0)
        assert res.status == 'replanned' and res.decision.plan.solved
        path = res.decision.plan.com_path
        return session, np.linalg.norm(path[-1] - path[0], axis=1)   # how far each node moves over the plan

    held, moved = first_plan()
    assert moved[1] < 1e-6 and moved[2] > 0.03                       # blue untouched, yellow pushed home
    assert held.controller.task.goals['blue'].xmax == pytest.approx(0.165)
    both_in = _state((0.0, 0.1), (0.16, 0.0), (-0.09, -0.09))        # both 1 cm inside
    assert held.cycle(_Obs(both_in), now_s=11.0, observation_stamp_s=11.0).status != 'done'
    assert held.controller.task is held.planning_task                # the last pushes: goal_margin for all
    home = _state((0.0, 0.1), (0.125, 0.0), (-0.125, -0.125))        # both at their regions' centers
    assert held.cycle(_Obs(home), now_s=12.0, observation_stamp_s=12.0).status == 'done'
    _, moved = first_plan(hold_margin=0.02)
    assert moved[1] > 0.005                                          # pushed toward 2 cm inside
    with pytest.raises(ValueError, match='hold_margin'):
        PlanningSession(_ToySession(), task, NAMES, hold_margin=0.03)


def test_nearest_first_plans_one_box_at_a_time_and_holds_the_placed_ones():
    """box_order='nearest_first': yellow is nearer its region than blue, so the first plan is for yellow
    alone (blue is no goal and the plan leaves it); once yellow is in, blue is the focus, the controller
    plans afresh (not counted as a failed execution) and yellow is held in its region; with both in the
    task is done. An unknown order is refused."""
    from nerfdyn_planner.session import PlanningSession

    task = Task({'blue': GoalRegion('blue', 0.08, -0.05, 0.17, 0.05),
                 'yellow': GoalRegion('yellow', -0.17, -0.17, -0.08, -0.08)})
    session = PlanningSession(_ToySession(), task, NAMES, RRTConfig(max_samples=3000, seed=0),
                              box_order='nearest_first')
    session.set_pusher_position([0.0, 0.1, 0.045])
    start = _state((0.0, 0.1), (-0.08, 0.0), (-0.05, -0.05))          # blue 16 cm out, yellow 4 cm
    first = session.cycle(_Obs(start), now_s=10.0, observation_stamp_s=10.0)
    assert session.focus == 'yellow' and set(session.controller.task.goals) == {'yellow'}
    assert first.status == 'replanned' and first.decision.plan.solved
    path = first.decision.plan.com_path
    assert np.linalg.norm(path[-1][2] - path[0][2]) > 0.02              # yellow pushed home
    yellow_in = _state((-0.1, -0.02), (-0.08, 0.0), (-0.125, -0.125))
    second = session.cycle(_Obs(yellow_in), now_s=11.0, observation_stamp_s=11.0)
    assert session.focus == 'blue' and second.status == 'replanned'
    assert set(session.controller.task.goals) == {'blue', 'yellow'}
    assert session.controller.task.goals['yellow'] == session._held_goals['yellow']
    assert session.controller.failed_executions == 0 and session.controller.replans == 2
    home = _state((0.0, 0.1), (0.125, 0.0), (-0.125, -0.125))
    assert session.cycle(_Obs(home), now_s=12.0, observation_stamp_s=12.0).status == 'done'
    assert session.focus is None and session.controller.task is session.planning_task
    with pytest.raises(ValueError, match='box_order'):
        PlanningSession(_ToySession(), task, NAMES, box_order='random')


def test_steer_direction_goes_round_then_behind_then_pushes():
    rrt = LatentRRT(ToyPushModel(), _one_object_task(), NAMES, RRTConfig(behind_distance=(0.04, 0.06)))
    target = np.array([[0.0, 0.0], [0.1, 0.0]])          # object 1 to (0.1, 0); the pusher's target unused

    def direction(pusher_xy):
        d = rrt.steer_direction(np.array([pusher_xy, [0.0, 0.0]]), target, 1, 0)
        return d / np.linalg.norm(d)

    assert np.allclose(direction((-0.05, 0.005)), (1.0, 0.0))              # aligned behind: push toward the goal
    d = direction((-0.05, 0.04))                                            # behind, off the line: onto it
    assert d[1] < 0 and abs(d[0]) < abs(d[1])
    d = direction((0.03, 0.01))                                             # goal side, close: round it,
    assert d[1] > 0.9 and d @ (0.03, 0.01) >= 0                             # on its side, never into it
    assert direction((0.03, 0.08))[0] < 0                                   # clear of it: back toward behind
    # the straight way to behind clears it: taken at once (to beside the approach point, (-0.05, 0.025))
    assert np.allclose(direction((0.02, 0.07)), np.array([-0.07, -0.045]) / np.hypot(0.07, 0.045))
    # beside it, the straight way would cross it: round it, tangentially (moving away from the goal side)
    d = direction((0.0, 0.05))
    assert d[0] < 0 and abs(d[1]) < 0.2
    assert np.allclose(rrt.steer_direction(np.array([[0.0, 0.0], [0.1, 0.1]]), target, -1, 0), (0.0, 0.0))
    # a big object (pusher and object touch at 6 cm): 6 cm beside it is inside the way round (7.5 cm)
    beside = np.array([[0.0, 0.06], [0.0, 0.0]])
    assert rrt.steer_direction(beside, target, 1, 0)[0] < 0                        # small: go round
    big = rrt.steer_direction(beside, target, 1, 0, touch=0.06)
    assert big[0] < 0 and big[1] > 0                                               # big: round it, moving out
    far_behind = rrt.steer_direction(np.array([[-0.12, 0.03], [0.0, 0.0]]), target, 1, 0, touch=0.06)
    assert np.allclose(far_behind, (-0.075 + 0.12, -0.03))                         # to 1.5 cm beyond touching


def test_steered_rrt_solves_the_toy_task():
    model = ToyPushModel()
    root = _state((-0.12, 0.05), (-0.04, 0.0))
    result = LatentRRT(model, _one_object_task(), NAMES,
                       RRTConfig(max_samples=4000, max_seconds=30, seed=0, steer=0.5, push_rollouts=0)).plan(root)
    assert result.solved
    assert np.all(np.linalg.norm(result.actions, axis=1) <= 0.02 + 1e-9)


def _rollout(model, root, actions):
    states = [root]
    for a in actions:
        states.append(model.step_batch([states[-1]], torch.as_tensor(a[None], dtype=torch.float32))[0])
    return states, np.stack([s.com[:, :2].numpy() for s in states])


def test_shortcut_straightens_free_moves_and_keeps_the_pushes():
    """A zig-zag approach (10 steps for 12 cm) then 4 pushes: the approach becomes 6 straight steps."""
    model = ToyPushModel()
    root = _state((-0.2 + 0.04, 0.0), (0.04, 0.0))
    zig = [np.array([0.012, 0.016]), np.array([0.012, -0.016])] * 5            # +12 cm in x, 0 in y, 10 steps
    push = [np.array([0.02, 0.0])] * 4
    actions = np.array(zig + push)
    states, com = _rollout(model, root, actions)
    rrt = LatentRRT(model, _one_object_task(), NAMES, RRTConfig())
    new_states, new_actions, new_com, saved = rrt.shortcut(states, actions, com, 0)
    assert saved == 4 and len(new_actions) == 10 and len(new_states) == len(new_com) == 11
    assert np.all(np.linalg.norm(new_actions, axis=1) <= 0.02 + 1e-9)
    _, replayed = _rollout(model, root, new_actions)
    assert np.allclose(replayed[-1], com[-1], atol=1e-6)                        # same end, pushes kept
    assert np.allclose(replayed, new_com, atol=1e-6)


def test_unsolved_plan_to_the_best_node_is_shortcut_too():
    """No budget to search: the plan is the seeded zig-zag approach and 3 pushes that leave the disc short
    of its goal. Its approach is straightened all the same, and it ends where it did."""
    model = ToyPushModel()
    root = _state((-0.2 + 0.04, 0.0), (0.04, 0.0))
    seed = np.array([np.array([0.012, 0.016]), np.array([0.012, -0.016])] * 5 + [np.array([0.02, 0.0])] * 3)
    plans = [LatentRRT(model, _one_object_task(), NAMES, RRTConfig(max_samples=len(seed) + 1, shortcut=on))
             .plan(root, seed_actions=seed) for on in (False, True)]
    assert not any(p.solved for p in plans) and all(p.cost == 1 for p in plans)
    assert len(plans[0].actions) == 13 and plans[1].stats['shortcut_steps'] == 3 and len(plans[1].actions) == 10
    assert np.allclose(plans[0].com_path[-1], plans[1].com_path[-1], atol=1e-6)
    _, replayed = _rollout(model, root, plans[1].actions)
    assert np.allclose(replayed, plans[1].com_path, atol=1e-6)


def test_shortcut_refuses_a_straight_line_through_an_object():
    """The pusher goes round a disc; the straight line would push it, so the detour stays (or is split)."""
    model = ToyPushModel()
    root = _state((-0.1, 0.0), (0.0, 0.0))
    around = [np.array([0.0, 0.02])] * 3 + [np.array([0.02, 0.0])] * 10 + [np.array([0.0, -0.02])] * 3
    actions = np.array(around)
    states, com = _rollout(model, root, actions)
    assert np.allclose(com[-1, 1], com[0, 1])                                   # the detour moved nothing
    rrt = LatentRRT(model, _one_object_task(), NAMES, RRTConfig())
    _, new_actions, new_com, _ = rrt.shortcut(states, actions, com, 0)
    _, replayed = _rollout(model, root, new_actions)
    assert np.allclose(replayed[:, 1], com[0, 1], atol=1e-6)                   # the disc never moves
    assert np.allclose(replayed[-1], com[-1], atol=1e-6) and np.allclose(replayed, new_com, atol=1e-6)


def test_objects_are_kept_off_the_border_but_may_start_there():
    """A disc 2.2 cm from the border (inside the 4 cm margin) and its goal along that border: the plan may
    move it, never toward the border (strict, no slack) or at most ``border_slack`` further out than observed."""
    model = ToyPushModel()
    root = _state((-0.1, 0.12), (-0.05, 0.178))
    task = Task({'blue': GoalRegion('blue', 0.02, 0.12, 0.12, 0.2)})
    lo = np.asarray(RRTConfig().workspace_min) + RRTConfig().object_margin
    hi = np.asarray(RRTConfig().workspace_max) - RRTConfig().object_margin
    for slack, drift in ((0.0, False), (0.005, False), (0.0, True)):
        cfg = RRTConfig(max_samples=3000, max_seconds=30, seed=0, steer=0.5, border_slack=slack, border_drift=drift)
        result = LatentRRT(model, task, NAMES, cfg).plan(root)
        assert result.solved
        disc = result.com_path[:, 1]
        beyond = (np.clip(lo - disc, 0, None) + np.clip(disc - hi, 0, None)).sum(1)   # the summed violation
        assert beyond[0] > 0
        if slack == 0:       # never further out than before (this toy has no drift for border_drift to allow)
            assert np.all(np.diff(beyond) <= 1e-4)
        else:
            assert np.all(beyond <= beyond[0] + slack + 1e-4)    # at most the slack beyond the observation


class _DriftingToy(ToyPushModel):
    """The toy, but the yellow disc (index 2) creeps 0.2 mm further toward +y in every step, pushed or not:
    the jitter a learned model gives an untouched box."""

    def step_batch(self, states, actions):
        out = super().step_batch(states, actions)
        for s in out:
            s.com[2, 1] += 2e-4
        return out


def test_a_box_the_model_jitters_past_the_border_neither_freezes_nor_frees_the_search():
    """Yellow starts past the border margin and drifts outward in the model at every step. Strict pruning
    (no slack) prunes every child: the search stops after ``stuck_expansions`` and says so. With the
    slack the tree grows and solves blue's task, with yellow never more than the slack further out."""
    inner = RRTConfig().workspace_max[1] - RRTConfig().object_margin
    root = _state((-0.12, 0.0), (-0.04, 0.0), (-0.1, inner + 0.01))
    task = Task({'blue': GoalRegion('blue', 0.08, -0.05, 0.17, 0.05)})
    strict = RRTConfig(max_samples=3000, max_seconds=30, seed=0, border_slack=0.0, stuck_expansions=64)
    result = LatentRRT(_DriftingToy(), task, NAMES, strict).plan(root)
    assert not result.solved and result.tree_size == 1 and result.stats['stuck']
    assert result.expansions < 64 + strict.batch + strict.push_rollouts * strict.push_rollout_steps
    never = replace(strict, stuck_expansions=0, max_samples=300)
    result = LatentRRT(_DriftingToy(), task, NAMES, never).plan(root)
    assert not result.stats['stuck'] and result.tree_size == 1 and result.expansions >= 299
    slack = replace(strict, border_slack=0.005)
    result = LatentRRT(_DriftingToy(), task, NAMES, slack).plan(root)
    assert result.solved and not result.stats['stuck']
    assert result.com_path[:, 2, 1].max() <= inner + 0.01 + 0.005 + 1e-4
    # border_drift: the drift happens whatever the action, so no child is pruned for it; one zero-action
    # step per parent it was asked about, counted as expansions
    drift = replace(strict, border_drift=True)
    result = LatentRRT(_DriftingToy(), task, NAMES, drift).plan(root)
    assert result.solved and not result.stats['stuck'] and 0 < result.stats['drift_steps'] < result.expansions
    assert result.stats['pruned'] == 0


class _DriftingToyWithRules(_DriftingToy):
    """The drifting toy with ``with_dynamics``: under ``pushed_only`` the untouched yellow disc stays put (the
    toy's plain pushing), as the learned model's rule keeps a box no contact reaches still."""

    def __init__(self):
        super().__init__()
        self.rules = []

    def with_dynamics(self, **overrides):
        self.rules.append(overrides)
        return ToyPushModel() if overrides == {'pushed_only': True} else self


def test_a_stuck_search_searches_again_under_pushed_only():
    """``stuck_pushed_only``: the strict search that stops stuck (every child pruned for the drift) is run
    again on the model's pushed_only twin, built once, and solves blue's task without moving yellow out."""
    inner = RRTConfig().workspace_max[1] - RRTConfig().object_margin
    root = _state((-0.12, 0.0), (-0.04, 0.0), (-0.1, inner + 0.01))
    task = Task({'blue': GoalRegion('blue', 0.08, -0.05, 0.17, 0.05)})
    cfg = RRTConfig(max_samples=3000, max_seconds=30, seed=0, stuck_expansions=64, stuck_pushed_only=True)
    model = _DriftingToyWithRules()
    rrt = LatentRRT(model, task, NAMES, cfg)
    result = rrt.plan(root)
    assert result.solved and result.stats['stuck_fallback'] and not result.stats['stuck']
    assert result.stats['stuck_first']['expansions'] > 0
    assert result.com_path[:, 2, 1].max() <= inner + 0.01 + 1e-6           # yellow never further out
    assert rrt.model is model                                              # the planner keeps its own model
    rrt.plan(root)
    assert model.rules == [{'pushed_only': True}]                          # the twin is built once
    # off (the default), or a model without inference switches: the stuck result stands
    off = replace(cfg, stuck_pushed_only=False)
    assert LatentRRT(_DriftingToyWithRules(), task, NAMES, off).plan(root).stats['stuck']
    plain = LatentRRT(_DriftingToy(), task, NAMES, cfg).plan(root)
    assert plain.stats['stuck'] and 'stuck_fallback' not in plain.stats
    # a search that is not stuck never asks for the twin
    free = _DriftingToyWithRules()
    LatentRRT(free, task, NAMES, cfg).plan(_state((-0.12, 0.0), (-0.04, 0.0), (-0.1, 0.0)))
    assert free.rules == []


class _ShovingToy(_DriftingToy):
    """The drifting toy, plus: a pusher step toward +y also shoves the yellow disc (index 2) 1 cm toward +y."""

    def step_batch(self, states, actions):
        out = super().step_batch(states, actions)
        for s, a in zip(out, actions, strict=True):
            if float(a[1]) > 1e-6:
                s.com[2, 1] += 0.01
        return out


def test_border_drift_still_prunes_a_push_toward_the_border():
    """An action that moves the out-of-margin disc further than the drift is pruned with border_drift on."""
    inner = RRTConfig().workspace_max[1] - RRTConfig().object_margin
    root = _state((-0.12, 0.0), (-0.04, 0.0), (-0.1, inner + 0.01))
    task = Task({'blue': GoalRegion('blue', 0.08, -0.05, 0.17, 0.05)})
    cfg = RRTConfig(max_samples=400, max_seconds=30, seed=0, border_drift=True, push_rollouts=0)
    result = LatentRRT(_ShovingToy(), task, NAMES, cfg).plan(root)
    assert result.stats['pruned'] > 0
    assert np.all(np.diff(result.com_path[:, 2, 1]) <= 2e-4 + 1e-6)      # only ever the drift


def test_moving_margin_prunes_moves_into_the_band_inside_the_border_margin():
    """With ``moving_margin`` a step that moves an object further into the band between object_margin and
    object_margin + moving_margin is refused; an object resting there, one moving back out of it, and the
    pusher are not; 0 turns the rule off."""
    cfg = RRTConfig(moving_margin=0.02)
    rrt = LatentRRT(ToyPushModel(), _one_object_task(), NAMES, cfg)
    band = cfg.workspace_max[1] - cfg.object_margin - 0.01          # 1 cm into the 2 cm band
    parent = np.array([[[0.0, 0.0], [0.0, band]]] * 4)               # (B, m, 2): the pusher (0), the disc (1)
    child = parent.copy()
    child[0, 1, 1] += 0.005                                          # the disc moves outward: pruned
    child[1, 1, 1] -= 0.005                                          # it moves back inward: kept
    child[2, 1, 1] += 0.001                                          # below free_motion: resting, kept
    child[3, 0, 1] += 0.01                                           # only the pusher moves: kept
    assert rrt.moving_toward_border(parent, child, 0).tolist() == [True, False, False, False]
    off = LatentRRT(ToyPushModel(), _one_object_task(), NAMES, RRTConfig())
    assert not off.moving_toward_border(parent, child, 0).any()
    with pytest.raises(ValueError, match='moving_margin'):
        RRTConfig(moving_margin=-0.01)


def test_plans_keep_a_pushed_object_out_of_the_moving_margin_band():
    """The disc's goal runs from 1 cm before the band up to the border. Without the rule the greedy push
    ends 5 mm into the band; with a 2 cm moving margin the plan still solves the task, never moving the
    disc into the band."""
    model = ToyPushModel()
    root = _state((-0.1, 0.0), (-0.04, 0.06))
    task = Task({'blue': GoalRegion('blue', -0.08, 0.13, 0.0, 0.2)})
    deepest = []
    for margin in (0.0, 0.02):
        cfg = RRTConfig(max_samples=3000, max_seconds=30, seed=0, steer=0.5, moving_margin=margin)
        result = LatentRRT(model, task, NAMES, cfg).plan(root)
        assert result.solved
        disc = result.com_path[:, 1]
        moved = np.linalg.norm(np.diff(disc, axis=0), axis=1) > cfg.free_motion
        deepest.append(float(disc[1:][moved, 1].max()))
    limit = RRTConfig().workspace_max[1] - RRTConfig().object_margin - 0.02
    assert deepest[0] > limit + 0.003 and deepest[1] <= limit + 1e-4


class _CreepingToy(ToyPushModel):
    """The toy, but the yellow disc (index 2) creeps 3 mm toward +y in every step, pushed or not: more than
    ``free_motion``, as a learned model can move a box resting in a cluster."""

    def step_batch(self, states, actions):
        out = super().step_batch(states, actions)
        for s in out:
            s.com[2, 1] += 0.003
        return out


def test_moving_margin_leaves_the_models_own_drift_of_a_resting_box_alone():
    """Yellow rests 1 cm into the band and creeps outward at every step whatever the pusher does: judged
    against the parent alone every child would be pruned; against the parent's zero-action child none is,
    and blue's task is solved (with ``border_drift``, which does the same for the border margin it creeps past)."""
    band = RRTConfig().workspace_max[1] - RRTConfig().object_margin - 0.01
    root = _state((-0.12, 0.0), (-0.04, 0.0), (-0.1, band))
    task = Task({'blue': GoalRegion('blue', 0.08, -0.05, 0.17, 0.05)})
    cfg = RRTConfig(max_samples=600, max_seconds=30, seed=0, moving_margin=0.02, border_drift=True)
    rrt = LatentRRT(_CreepingToy(), task, NAMES, cfg)
    parent = root.com[None, :, :2].numpy().astype(np.float64)
    child = np.stack([c.com[:, :2].numpy() for c in _CreepingToy().step_batch([root], torch.zeros(1, 2))])
    assert rrt.moving_toward_border(parent, child, 0)[0]             # the creep alone, against the parent
    result = rrt.plan(root)
    assert result.solved and result.stats['pruned'] == 0 and result.stats['drift_steps'] > 0


def test_border_slack_and_stuck_expansions_are_validated():
    with pytest.raises(ValueError, match='border_slack'):
        RRTConfig(border_slack=-0.001)
    with pytest.raises(ValueError, match='stuck_expansions'):
        RRTConfig(stuck_expansions=-1)


class _PlacingToy(_ToySession):
    """A toy world model that can place its pusher; it records the templates it was given."""

    def __init__(self):
        super().__init__()
        self.templates = []

    def encode_observation(self, obs):
        state = super().encode_observation(obs)
        out = ToyState(state.com.clone(), state.labels, state.pusher)
        out.pusher_model = state.pusher_model                      # which view's latent this encoding holds
        return out

    def place_pusher(self, state, xy, template=None):
        self.templates.append(template)
        com = state.com.clone()
        com[state.pusher, :2] = torch.as_tensor(np.asarray(xy[:2], np.float32))
        return ToyState(com, state.labels, state.pusher)


def test_session_plans_from_the_pusher_where_the_robot_has_it():
    from nerfdyn_planner.session import PlanningSession

    model = _PlacingToy()
    session = PlanningSession(model, _one_object_task(), NAMES, RRTConfig(max_samples=3000, seed=0))
    session.set_pusher_position([-0.12, 0.0, 0.045])
    seen = _state((-0.105, 0.012), (-0.04, 0.0))                  # the images put the pusher 2 cm off
    seen.pusher_model = 'occluded view'
    res = session.cycle(_Obs(seen), now_s=10.0, observation_stamp_s=10.0)
    assert res.pusher_error == pytest.approx(np.hypot(0.015, 0.012), abs=1e-6)
    assert np.allclose(res.centers['red'][:2], (-0.12, 0.0))        # planned from the robot's position
    assert model.templates == ['occluded view']                     # no clean view yet: its own latent
    clean = _state((-0.1, 0.002), (-0.04, 0.0))                   # 2 mm off: an unoccluded view
    clean.pusher_model = 'clean view'
    session.envelope.reset()
    session.set_pusher_position([-0.1, 0.0, 0.045])
    session.cycle(_Obs(clean), now_s=11.0, observation_stamp_s=11.0)
    session.cycle(_Obs(seen), now_s=12.0, observation_stamp_s=12.0)
    assert model.templates[1:] == ['clean view', 'clean view']      # the clean latent is kept
    off = PlanningSession(_PlacingToy(), _one_object_task(), NAMES, RRTConfig(max_samples=300), place_pusher=False)
    off.set_pusher_position([-0.12, 0.0, 0.045])
    assert off.cycle(_Obs(seen), now_s=10.0, observation_stamp_s=10.0).pusher_error is None


def test_push_rollouts_seed_the_tree_with_a_solution():
    """Two discs, each to its own region: one greedy push sequence (each disc in turn pushed along its
    steered line) solves the toy task before any random sample, and the model reproduces the path."""
    task = Task({'blue': GoalRegion('blue', 0.08, -0.05, 0.17, 0.05),
                 'yellow': GoalRegion('yellow', -0.17, -0.17, -0.08, -0.08)})
    model = ToyPushModel()
    root = _state((-0.12, 0.05), (-0.04, 0.0), (0.05, 0.08))
    plain = LatentRRT(model, task, NAMES,
                      RRTConfig(max_samples=3000, max_seconds=60, seed=0, push_rollouts=0)).plan(root)
    result = LatentRRT(model, task, NAMES,
                       RRTConfig(max_samples=3000, max_seconds=60, seed=0, push_rollouts=8)).plan(root)
    assert result.solved and result.stats['solved_by_push_rollout']
    assert result.tree_size == result.stats['rollout_branch_steps'] + 1 < plain.tree_size / 5
    assert np.all(np.linalg.norm(result.actions, axis=1) <= 0.02 + 1e-6)
    _, replayed = _rollout(model, root, result.actions)
    # a shortcut may drop a nudge below free_motion (2 mm); the path keeps the states after it
    assert np.allclose(replayed, result.com_path, atol=RRTConfig.free_motion)
    cost, _ = GoalCost(task, (1, 2, 3), NAMES)(replayed[-1:])
    assert cost[0] == 0


def test_push_rollouts_do_nothing_when_every_object_is_home_or_time_is_up():
    task = _one_object_task()
    rrt = LatentRRT(ToyPushModel(), task, NAMES, RRTConfig(push_rollouts=4))
    cost, no_border = GoalCost(task, (1, 2), NAMES[:2]), lambda c: np.zeros(len(c))
    branch, spent = rrt.push_rollouts(_state((-0.12, 0.0), (0.12, 0.0)), cost, None, no_border, 100)
    assert branch is None and spent == 0
    away = _state((-0.12, 0.0), (-0.04, 0.0))
    branch, spent = rrt.push_rollouts(away, cost, None, no_border, 100, deadline=0.0)     # the plan's time is up
    assert branch is None and spent == 0
    branch, spent = rrt.push_rollouts(away, cost, None, no_border, 100)
    assert branch is not None and spent > 0


def test_step_cost_ends_an_unsolved_plan_at_a_nearer_node():
    """Same tree (same seed), no solution within the budget: with a cost per step the plan ends at a node
    no deeper than the nearest one, and a high cost ends it well short of it."""
    root = _state((-0.12, 0.05), (-0.04, 0.0))
    plans = {c: LatentRRT(ToyPushModel(), _one_object_task(), NAMES,
                          RRTConfig(max_samples=120, seed=1, shortcut=False, push_rollouts=0, step_cost=c)).plan(root)
             for c in (0.0, 0.002, 0.05)}
    assert not any(p.solved for p in plans.values())
    assert len({p.tree_size for p in plans.values()}) == 1
    assert len(plans[0.05].actions) <= len(plans[0.002].actions) <= len(plans[0.0].actions)
    assert len(plans[0.05].actions) < len(plans[0.0].actions)


def test_contact_tolerance_keeps_pushing_instead_of_backing_off():
    """The pusher at a disc's back, 1.2 cm off the push line (+x): without contact_tolerance it backs off to
    re-align; with it (the default, 2 cm) it pushes on, bending back toward the line."""
    node = np.array([[-0.045, 0.012], [0.0, 0.0]])
    target = np.array([[0.0, 0.0], [0.1, 0.0]])
    back = LatentRRT(ToyPushModel(), _one_object_task(), NAMES,
                     RRTConfig(contact_tolerance=0.0)).steer_direction(node, target, 1, 0, 0.04)
    on = LatentRRT(ToyPushModel(), _one_object_task(), NAMES,
                   RRTConfig()).steer_direction(node, target, 1, 0, 0.04)
    assert back[0] < 0
    assert on[0] > 0 and on[1] < 0


def test_push_rollout_aims_center_then_nearest_point_then_jittered():
    rrt = LatentRRT(ToyPushModel(), _one_object_task(), NAMES, RRTConfig(seed=0))
    region = _one_object_task().goals['blue']                   # x 0.08..0.17, y -0.05..0.05
    xy = np.array([-0.04, 0.12])
    assert np.allclose(rrt._aim(region, xy, 0), region.center)
    assert np.allclose(rrt._aim(region, xy, 1), (0.09, 0.04))    # the nearest corner, 1 cm inside
    jittered = rrt._aim(region, xy, 2)
    assert region.contains(jittered) and not np.allclose(jittered, region.center)


def _glued_world(states, actions):
    """A world where the discs do not move: the pusher slides over them (every push plan fails)."""
    out = []
    for s, a in zip(states, actions, strict=True):
        com = s.com.clone()
        com[s.pusher, :2] += a
        out.append(ToyState(com, s.labels, s.pusher))
    return out


def _run_until_nothing_is_sent(mpc: MPCController, s: ToyState, cycles: int = 200):
    """Step the controller in the glued world until a cycle sends nothing: (that decision, the state)."""
    for _ in range(cycles):
        d = mpc.step(s)
        if d.action is None:
            break
        s = _glued_world([s], torch.as_tensor(d.action[None], dtype=torch.float32))[0]
    return d, s


def test_a_box_sliding_into_the_border_band_makes_the_controller_replan_only_with_border_replan():
    """Yellow, a bystander 3.5 cm from the edge (0.5 cm into the 4 cm band), slides 1 cm toward it (less than the
    3 cm deviation threshold): ``border_replan`` catches it; off, the plan goes on. Sliding inward is no reason."""
    for border_replan, slide, expected in ((0.005, 0.01, 'replanned'), (0.0, 0.01, 'executing'),
                                           (0.005, -0.01, 'executing')):
        model = ToyPushModel()
        mpc = MPCController(model, _one_object_task(), NAMES, RRTConfig(max_samples=4000, max_seconds=30, seed=0),
                            MPCConfig(candidates=1, replan_threshold=0.03, border_replan=border_replan))
        s = _state((-0.10, 0.0), (-0.04, 0.0), (0.0, 0.165))
        d = mpc.step(s)
        assert d.status == 'replanned'
        s = model.step_batch([s], torch.as_tensor(d.action[None], dtype=torch.float32))[0]
        assert mpc.border_entry(s) == pytest.approx(0.0, abs=1e-6)
        s.com[2, 1] += slide
        assert mpc.border_entry(s) == pytest.approx(max(slide, 0.0), abs=1e-6)
        assert mpc.step(s).status == expected, (border_replan, slide)
    with pytest.raises(ValueError, match='border_replan'):
        MPCConfig(border_replan=-0.01)


def test_mpc_gives_up_after_max_failed_executions_as_the_paper_counts_them():
    """Each plan's execution fails (the disc is glued down): the third failure ends the task, for good,
    until a reset refills the budget. The first plan is no failure, so three failures take three plans."""
    mpc = MPCController(ToyPushModel(), _one_object_task(), NAMES, RRTConfig(max_samples=3000, seed=0),
                        MPCConfig(candidates=1, replan_threshold=0.01, max_replans=50, max_failed_executions=3))
    d, s = _run_until_nothing_is_sent(mpc, _state((-0.10, 0.0), (-0.04, 0.0)))
    assert d.status == 'no_plan' and d.info['budget_spent'] == 'failed_executions'
    assert 'failed to execute 3 times' in d.info['reason']
    assert (mpc.failed_executions, mpc.replans) == (3, 3)
    assert mpc.step(s).info['budget_spent'] == 'failed_executions'          # it stays given up
    mpc.reset(budget=True)
    assert mpc.failed_executions == 0 and mpc.step(s).status == 'replanned'


def test_the_replan_budget_is_counted_by_the_controller():
    mpc = MPCController(ToyPushModel(), _one_object_task(), NAMES, RRTConfig(max_samples=3000, seed=0),
                        MPCConfig(candidates=1, replan_threshold=0.01, max_replans=2))
    d, _ = _run_until_nothing_is_sent(mpc, _state((-0.10, 0.0), (-0.04, 0.0)))
    assert d.info['budget_spent'] == 'plans' and mpc.replans == 2 and mpc.failed_executions == 2


@pytest.mark.parametrize('boxes', [1, 2])
def test_session_push_budget_scales_with_the_boxes_the_task_places(boxes):
    from nerfdyn_planner.budget import BudgetConfig
    from nerfdyn_planner.session import PlanningSession

    goals = {'blue': GoalRegion('blue', 0.08, -0.05, 0.17, 0.05),
             'yellow': GoalRegion('yellow', -0.17, -0.17, -0.08, -0.08)}
    task = Task(dict(list(goals.items())[:boxes]))
    session = PlanningSession(_ToySession(), task, NAMES, RRTConfig(max_samples=3000, seed=0),
                              MPCConfig(max_replans=3), budget=BudgetConfig(max_pushes=0, pushes_per_box=2,
                                                                            plans_per_box=4))
    assert (session.budget.pushes, session.budget.plans, session.budget.seconds) == (2 * boxes, 4 * boxes, None)
    assert session.controller.cfg.max_replans == 4 * boxes
    session.set_pusher_position([-0.12, 0.0, 0.045])
    s = _state((-0.12, 0.0), (-0.04, 0.0), (0.0, 0.1))
    for i in range(2 * boxes):
        res = session.cycle(_Obs(s), now_s=10.0 + i, observation_stamp_s=10.0 + i)
        assert res.command is not None and res.budget_spent is None
        s = session.model.step_batch([s], torch.as_tensor(res.command[None, :2] - s.com[0, :2].numpy(),
                                                           dtype=torch.float32))[0]
    res = session.cycle(_Obs(s), now_s=20.0, observation_stamp_s=20.0)
    assert res.command is None and res.budget_spent == 'pushes' and 'pushes budget spent' in res.reason
    assert session.summary()['pushes'] == 2 * boxes
    session.reset()                                                    # a new attempt: budgets refilled
    assert session.pushes == 0 and session.budget.spent(session.pushes, session.task_seconds) is None


def test_a_re_anchoring_keeps_the_budgets_and_a_new_attempt_refills_them():
    from nerfdyn_planner.budget import BudgetConfig
    from nerfdyn_planner.session import PlanningSession

    session = PlanningSession(_ToySession(), _one_object_task(), NAMES, RRTConfig(max_samples=3000, seed=0),
                              budget=BudgetConfig(max_pushes=1))
    session.set_pusher_position([-0.12, 0.0, 0.045])
    s = _state((-0.12, 0.0), (-0.04, 0.0))
    assert session.cycle(_Obs(s), now_s=10.0, observation_stamp_s=10.0).command is not None
    session.reset(new_attempt=False)
    session.set_pusher_position([-0.12, 0.0, 0.045])
    assert session.cycle(_Obs(s), now_s=11.0, observation_stamp_s=11.0).budget_spent == 'pushes'
    session.reset()
    session.set_pusher_position([-0.12, 0.0, 0.045])
    assert session.cycle(_Obs(s), now_s=12.0, observation_stamp_s=12.0).command is not None


class _ChainToy(ToyPushModel):
    """The toy with disc–disc contact and footprints: a disc that moved shoves a disc it then overlaps along
    their line of centers until they touch (a few passes, so chains propagate)."""

    def footprint_radii(self, state) -> np.ndarray:
        radii = np.full(len(state.com), self.r)
        radii[state.pusher] = self.rp
        return radii

    def step_batch(self, states, actions):
        out = super().step_batch(states, actions)
        for before, after in zip(states, out, strict=True):
            com = after.com
            moved = {i for i in range(len(com)) if i != after.pusher and not torch.equal(com[i], before.com[i])}
            for _ in range(3):
                for i in list(moved):
                    for k in range(len(com)):
                        if k in (i, after.pusher):
                            continue
                        d = com[k, :2] - com[i, :2]
                        if 1e-9 < float(d.norm()) < 2 * self.r:
                            com[k, :2] = com[i, :2] + d / d.norm() * 2 * self.r
                            moved.add(k)
        return out


def test_push_detour_takes_a_box_round_a_placed_one_in_its_way():
    """Blue must go down past yellow, which sits in its own region right on blue's straight line: the plain
    push rollouts shove yellow out on the way, with push_detour they take blue round it and leave yellow put."""
    task = Task({'blue': GoalRegion('blue', -0.05, -0.17, 0.05, -0.08),
                 'yellow': GoalRegion('yellow', -0.05, -0.04, 0.05, 0.04)})
    root = _state((0.0, 0.15), (0.0, 0.08), (0.0, 0.0))
    cost, no_border = GoalCost(task, (1, 2, 3), NAMES), lambda c: np.zeros(len(c))
    model = _ChainToy()
    radii = model.footprint_radii(root)
    yellow_moves = {}
    for detour in (False, True):
        rrt = LatentRRT(model, task, NAMES, RRTConfig(push_rollouts=2, push_detour=detour, seed=0))
        branch, _ = rrt.push_rollouts(root, cost, radii, no_border, 2000)
        coms = branch[2]
        yellow_moves[detour] = float(np.linalg.norm(coms[:, 2] - root.com[2, :2].numpy(), axis=1).max())
        if detour:
            assert branch[3][-1] == 0                       # solved: both discs in their regions
    assert yellow_moves[True] < RRTConfig.free_motion       # yellow never touched
    assert yellow_moves[False] > 0.02                       # the straight line shoves it


def test_detour_point_is_the_aim_when_the_line_is_clear():
    rrt = LatentRRT(_ChainToy(), _one_object_task(), NAMES, RRTConfig(push_detour=True))
    com = np.array([[0.0, 0.15], [0.0, 0.08], [0.10, 0.0]])
    radii = np.array([0.015, 0.025, 0.025])
    aim = np.array([0.0, -0.12])
    assert np.array_equal(rrt.detour_point(com, 1, aim, 0, radii), aim)        # yellow 10 cm off the line
    com[2] = [0.01, 0.0]                                                       # now across it, right of the line
    via = rrt.detour_point(com, 1, aim, 0, radii)                              # sideways, away from it
    assert via == pytest.approx([0.01 - (0.05 + 2 * RRTConfig.clearance), 0.08])
    com[2] = [0.0, -0.2]                                                       # beyond the aim: not in the way
    assert np.array_equal(rrt.detour_point(com, 1, aim, 0, radii), aim)


class _FootprintToy(ToyPushModel):
    """The toy with footprints but, as a sparse adjacency makes the model, no disc–disc contact: a disc pushed
    into another passes through it, the other left where it was."""

    def footprint_radii(self, state) -> np.ndarray:
        radii = np.full(len(state.com), self.r)
        radii[state.pusher] = self.rp
        return radii


def test_chain_guard_prunes_a_step_that_shoves_a_box_into_the_band():
    """Blue is pushed 4 cm up into yellow, 1 cm outside the band: yellow, moved on by the part of blue's motion
    it was not predicted to make, would lie in the band. Predicted to go along, moving away from it, already in
    the band, the guard off or no footprints: not pruned."""
    cfg = RRTConfig(chain_guard=True)
    edge = cfg.workspace_max[1] - cfg.object_margin                     # where the band starts
    rrt = LatentRRT(_FootprintToy(), _one_object_task(), NAMES, cfg)
    radii = np.array([0.015, 0.025, 0.025])
    parent = np.array([[0.0, edge - 0.15], [0.0, edge - 0.08], [0.0, edge - 0.01]])
    child = parent + [[0.0, 0.04], [0.0, 0.04], [0.0, 0.0]]             # blue 3 cm below yellow: touching
    assert rrt.chain_shove(parent, child, 0, radii)[0]
    along = child + [[0.0, 0.0], [0.0, 0.0], [0.0, 0.04]]               # the model shoves yellow itself
    assert not rrt.chain_shove(parent, along, 0, radii)[0]
    half = child + [[0.0, 0.0], [0.0, 0.0], [0.0, 0.005]]               # only part of the way: still in
    assert rrt.chain_shove(parent, half, 0, radii)[0]
    far = parent + [[0.0, 0.01], [0.0, 0.01], [0.0, 0.0]]               # 6 cm apart: not touching
    assert not rrt.chain_shove(parent, far, 0, radii)[0]
    beside = np.array([[-0.055, edge + 0.01], [-0.055, edge - 0.01], [0.0, edge - 0.01]])
    away = beside + [[0.0, -0.02], [0.0, -0.02], [0.0, 0.0]]           # blue beside yellow, pulled down
    assert not rrt.chain_shove(beside, away, 0, radii)[0]
    inside = parent + [[0.0, 0.0], [0.0, 0.0], [0.0, 0.02]]             # yellow starts in the band
    assert not rrt.chain_shove(inside, inside + (child - parent), 0, radii)[0]
    assert not rrt.chain_shove(parent, child, 0, None)[0]
    off = LatentRRT(_FootprintToy(), _one_object_task(), NAMES, RRTConfig())
    assert not off.chain_shove(parent, child, 0, radii)[0]


def test_placed_guard_prunes_a_step_that_shoves_a_placed_box_out_of_its_region():
    """Yellow rests in its region, 1 cm inside its top edge, far from the border band; blue is pushed 4 cm up
    into it. Shoved on by what the model did not predict it to move, yellow would leave its region: pruned
    with placed_guard, not with chain_guard alone. Predicted to go along, predicted out already (the cost's
    to judge), not in its region at the parent, no goals given or the guard off: not pruned."""
    task = Task({'blue': GoalRegion('blue', -0.05, 0.05, 0.05, 0.12),
                 'yellow': GoalRegion('yellow', -0.05, -0.05, 0.05, 0.01)})
    rrt = LatentRRT(_FootprintToy(), task, NAMES, RRTConfig(placed_guard=True))
    goals = rrt.goal_boxes(GoalCost(task, (1, 2, 3), NAMES), 3)
    assert np.isinf(goals[0][0]).all() and goals[1][2] == pytest.approx([0.05, 0.01])
    radii = np.array([0.015, 0.025, 0.025])
    parent = np.array([[0.0, -0.15], [0.0, -0.08], [0.0, 0.0]])
    child = parent + [[0.0, 0.04], [0.0, 0.04], [0.0, 0.0]]             # blue 4 cm below yellow: touching
    assert rrt.chain_shove(parent, child, 0, radii, None, goals)[0]
    band_only = LatentRRT(_FootprintToy(), task, NAMES, RRTConfig(chain_guard=True))
    assert not band_only.chain_shove(parent, child, 0, radii, None, goals)[0]
    along = child + [[0.0, 0.0], [0.0, 0.0], [0.0, 0.04]]               # predicted out: not the guard's
    assert not rrt.chain_shove(parent, along, 0, radii, None, goals)[0]
    small = parent + [[0.0, 0.005], [0.0, 0.005], [0.0, 0.0]]           # 5 mm unpredicted: still inside
    small[1, 1] = -0.045
    assert not rrt.chain_shove(small - [[0, 0.005], [0, 0.005], [0, 0]], small, 0, radii, None, goals)[0]
    out = parent + [[0.0, 0.0], [0.0, 0.0], [0.0, 0.02]]                # yellow not placed at the parent
    assert not rrt.chain_shove(out, out + (child - parent), 0, radii, None, goals)[0]
    assert not rrt.chain_shove(parent, child, 0, radii)[0]
    off = LatentRRT(_FootprintToy(), task, NAMES, RRTConfig())
    assert not off.chain_shove(parent, child, 0, radii, None, goals)[0]


def _flagged_steps(rrt: LatentRRT, com_path: np.ndarray, radii: np.ndarray,
                   goals: tuple[np.ndarray, np.ndarray] | None = None) -> int:
    """How many steps of a path ``rrt``'s chain and placed guards prune, shoves summed along the path."""
    flagged, carried = 0, None
    for a, b in pairwise(com_path):
        pruned, carried = rrt.chain_shove(a, b, 0, radii, carried, goals)
        flagged += pruned
    return flagged


def test_chain_guard_sums_the_shoves_of_a_long_push():
    """Blue pushes yellow, 2.5 cm outside the band, 1 cm a step; the model moves yellow only 2 mm of each:
    8 mm a step unpredicted, so the third step would take it into the band."""
    cfg = RRTConfig(chain_guard=True)
    edge = cfg.workspace_max[1] - cfg.object_margin
    rrt = LatentRRT(_FootprintToy(), _one_object_task(), NAMES, cfg)
    radii = np.array([0.015, 0.025, 0.025])
    com = np.array([[0.0, edge - 0.115], [0.0, edge - 0.075], [0.0, edge - 0.025]])
    step = np.array([[0.0, 0.01], [0.0, 0.01], [0.0, 0.002]])
    carried, pruned = None, []
    for _ in range(3):
        p, carried = rrt.chain_shove(com, com + step, 0, radii, carried)
        pruned.append(p)
        com = com + step
    assert pruned == [False, False, True]
    assert carried[2] == pytest.approx([0.0, 0.024])
    assert carried[:2] == pytest.approx(np.zeros((2, 2)))
    assert not rrt.chain_shove(com - step, com, 0, radii)[0]                   # that step alone: kept


def test_plans_with_the_chain_guard_never_shove_a_box_into_the_band():
    """Blue's region reaches up to yellow, which rests 1 cm outside the band: pushed straight up, blue runs
    into yellow's footprint, which the model (no disc–disc contact) leaves in place. With the guard the plan
    still solves the task, and no step of it would shove yellow into the band."""
    model = _FootprintToy()
    edge = RRTConfig().workspace_max[1] - RRTConfig().object_margin
    root = _state((0.0, edge - 0.2), (0.0, edge - 0.13), (0.0, edge - 0.01))
    task = Task({'blue': GoalRegion('blue', -0.1, edge - 0.06, 0.1, edge)})
    radii = model.footprint_radii(root)
    flagged = {}
    for guard in (False, True):
        cfg = RRTConfig(max_samples=3000, max_seconds=30, seed=0, steer=0.5, push_rollouts=2, chain_guard=guard)
        rrt = LatentRRT(model, task, NAMES, cfg)
        result = rrt.plan(root)
        assert result.solved
        flagged[guard] = _flagged_steps(LatentRRT(model, task, NAMES, replace(cfg, chain_guard=True)),
                                        result.com_path, radii)
    assert flagged[False] > 0 and flagged[True] == 0


def test_plans_with_the_placed_guard_never_shove_a_placed_box_out():
    """Yellow rests in its region on blue's straight way to its own: pushed straight, blue runs through
    yellow's footprint, which the model (no disc–disc contact) leaves in place until the pusher reaches it.
    Without the guard the search ends on such a path, unsolved; with placed_guard it goes round yellow and
    solves the task, and no step of its plan would shove yellow out of its region."""
    model = _FootprintToy()
    root = _state((0.0, -0.17), (0.0, -0.1), (0.0, -0.02))
    task = Task({'blue': GoalRegion('blue', -0.04, 0.04, 0.04, 0.12),
                 'yellow': GoalRegion('yellow', -0.05, -0.06, 0.05, 0.0)})
    radii = model.footprint_radii(root)
    flagged = {}
    for guard in (False, True):
        cfg = RRTConfig(max_samples=3000, max_seconds=30, seed=0, steer=0.5, push_rollouts=2, placed_guard=guard)
        result = LatentRRT(model, task, NAMES, cfg).plan(root)
        assert result.solved == guard
        judge = LatentRRT(model, task, NAMES, replace(cfg, placed_guard=True))
        flagged[guard] = _flagged_steps(judge, result.com_path, radii,
                                        judge.goal_boxes(GoalCost(task, (1, 2, 3), NAMES), 3))
    assert flagged[False] > 0 and flagged[True] == 0
