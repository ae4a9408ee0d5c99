"""GNN dynamics: adjacency, quasi-static rule, controlled node, caching, T(q) by warping, training."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from nerfdyn_model.checkpoint import CheckpointError, load_dynamics, save_checkpoint, save_dynamics, weights_digest
from nerfdyn_model.dynamics import (
    DynamicsConfig,
    GraphState,
    PropagationNetwork,
    adjacency_after_drift,
    adjacency_from_occupancy,
    carry_prediction,
    dilate_occupancy,
    drift_adjacency_table,
    one_step_loss,
)
from nerfdyn_model.train_dynamics import VARIANTS, PairSet, build_pairs, drifted_adjacency, rollout, rollout_loss
from nerfdyn_model.world_model import WorldModel


def _box_grid(grid, lo, hi) -> torch.Tensor:
    """(D, H, W) bool occupancy of voxels with index lo <= (z, y, x) < hi."""
    occ = torch.zeros(grid, dtype=torch.bool)
    occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
    return occ


def _net(k: int = 8, **overrides) -> PropagationNetwork:
    torch.manual_seed(0)
    return PropagationNetwork(DynamicsConfig(latent_dim=k, hidden=(32, 32), edge_dim=16, **overrides))


def test_adjacency_overlapping_vs_separated_boxes():
    grid = (4, 16, 16)
    a = _box_grid(grid, (0, 2, 2), (3, 6, 6))
    touching = _box_grid(grid, (0, 5, 5), (3, 9, 9))        # shares voxels with a
    near = _box_grid(grid, (0, 2, 7), (3, 6, 10))            # one empty voxel between it and a
    far = _box_grid(grid, (0, 11, 11), (3, 15, 15))
    A = adjacency_from_occupancy(torch.stack([a, touching, near, far]).unsqueeze(0))[0]
    assert A[0, 1] and A[1, 0]
    assert not A[0, 2] and not A[0, 3] and not A[1, 3]
    assert not A.diagonal().any()
    dil = adjacency_from_occupancy(torch.stack([a, touching, near, far]).unsqueeze(0), radius=1)[0]
    assert dil[0, 2] and dil[2, 0]                          # the dilated grids bridge the one-voxel gap
    assert not dil[0, 3]
    assert dilate_occupancy(a, 1).sum() > a.sum()
    # only the pairs with node 2 read the grown grids: 0-2 bridged; 2's and 0's gaps to 3 stay
    grids = torch.stack([a, touching, near, far, _box_grid(grid, (0, 7, 2), (3, 10, 6))]).unsqueeze(0)
    assert adjacency_from_occupancy(grids, radius=1)[0, 0, 4]       # a and the fifth: one voxel apart
    node2 = torch.tensor([[False, False, True, False, False]])
    only = adjacency_from_occupancy(grids, radius=1, dilated=node2)[0]
    assert only[0, 2] and only[2, 0] and only[0, 1]                 # grown for 2's pairs, touching as it is
    assert not only[0, 4] and not only[4, 0] and not only[2, 3]     # 0-4 not 2's pair: no bridge
    assert torch.equal(adjacency_from_occupancy(grids, radius=0, dilated=node2), adjacency_from_occupancy(grids))
    both = adjacency_from_occupancy(grids, radius=1, dilated=node2 | torch.tensor([[0, 0, 0, 0, 1]]).bool())[0]
    assert both[0, 2] and both[0, 4] and not both[2, 3]             # 4's pairs grown too
    with pytest.raises(ValueError, match='exclude'):
        DynamicsConfig(dilate_pusher_only=True, dilate_moved_only=True)


def _graph(B=2, m=4, k=8, seed=0) -> GraphState:
    g = torch.Generator().manual_seed(seed)
    return GraphState(torch.randn(B, m, k, generator=g), torch.rand(B, m, 3, generator=g) * 0.2,
                      torch.zeros(B, dtype=torch.long), torch.ones(B, m, dtype=torch.bool))


@pytest.mark.parametrize('radius', [1, 2, 5])
def test_dilation_by_shifted_slices_is_the_3d_max_pool(radius):
    """The separable dilation gives the grids a (2r+1)^3 max pool with zero padding gives (clipped at the grid,
    also where the kernel is larger than the grid)."""
    g = torch.Generator().manual_seed(radius)
    for shape in ((2, 3, 8, 32, 32), (1, 2, 2, 3, 3)):
        occ = torch.rand(shape, generator=g) > 0.9
        pooled = torch.nn.functional.max_pool3d(occ.reshape(-1, 1, *shape[-3:]).float(), 2 * radius + 1, stride=1,
                                                padding=radius) > 0
        assert torch.equal(dilate_occupancy(occ, radius), pooled.reshape(shape))
    assert torch.equal(dilate_occupancy(occ, 0), occ)


def test_drift_table_tells_which_drifts_part_or_join_two_boxes():
    grid = (4, 16, 16)
    pusher = _box_grid(grid, (0, 6, 2), (2, 9, 5))          # x 2-4, y 6-8
    box = _box_grid(grid, (0, 6, 4), (3, 10, 8))            # x 4-7, y 6-9: sharing x = 4 with the pusher
    far = _box_grid(grid, (0, 6, 9), (3, 10, 12))           # x 9-11: one voxel clear of the box
    occ = torch.stack([pusher, box, far]).unsqueeze(0)
    table = drift_adjacency_table(occ, 0, 3)
    assert table.shape == (1, 3, 3, 7, 7)
    assert torch.equal(table[..., 3, 3], adjacency_from_occupancy(occ))
    zero = torch.zeros(1, 3, 2, dtype=torch.long)
    assert torch.equal(adjacency_after_drift(table, zero), adjacency_from_occupancy(occ))

    def after(box_drift, far_drift=(0, 0)):
        off = torch.tensor([[[0, 0], list(box_drift), list(far_drift)]])
        return adjacency_after_drift(table, off)[0]

    assert after((0, 0))[0, 1] and after((0, 0))[1, 0]
    assert not after((0, 1))[0, 1] and not after((0, 1))[1, 0]   # the box ran ahead of the pusher: parted
    assert after((0, -2))[0, 1]                                   # pressed into it: still touching
    assert not after((0, 0))[1, 2] and after((0, 2))[1, 2]        # two voxels closer to the far box: contact
    assert after((0, 0), (0, -2))[1, 2]                           # the same, the far box moving instead
    assert after((0, 5), (0, 5))[1, 2] == after((0, 0))[1, 2]     # a common drift changes nothing between them
    assert not after((0, 9))[0, 1]                                # beyond S: clipped to S, still parted
    assert not table[0, 0, 0].any()                               # no self-edges


def test_quasi_static_rule_keeps_isolated_latents_bit_identical():
    net = _net()
    graph = _graph()
    A = torch.zeros(2, 4, 4, dtype=torch.bool)
    A[:, 1, 0] = True                                       # only node 1 feels the pusher (node 0)
    z, c, touched = net(graph, adjacency=A)
    assert torch.equal(z[:, 2:], graph.latents[:, 2:]) and torch.equal(c[:, 2:], graph.centers[:, 2:])
    assert not torch.equal(z[:, 1], graph.latents[:, 1])
    assert touched[:, 1].all() and not touched[:, 2:].any()
    z_nq, _, _ = net(graph, adjacency=A, quasi_static=False)
    assert not torch.equal(z_nq[:, 2:], graph.latents[:, 2:])  # without the rule the GNN moves them


def test_pushed_only_moves_what_a_chain_of_contacts_from_the_pusher_reaches():
    """Pusher 0 touches box 1, box 1 touches box 2; boxes 3 and 4 rest against each other, apart."""
    graph = _graph(m=5)
    A = torch.zeros(2, 5, 5, dtype=torch.bool)
    for i, j in ((0, 1), (1, 2), (3, 4)):
        A[:, i, j] = A[:, j, i] = True
    z, c, touched = _net(pushed_only=True)(graph, adjacency=A)
    assert touched[:, 1:3].all() and not touched[:, 3:].any()
    assert not torch.equal(z[:, 2], graph.latents[:, 2])                  # two contacts from the pusher
    assert torch.equal(z[:, 3:], graph.latents[:, 3:]) and torch.equal(c[:, 3:], graph.centers[:, 3:])
    z_paper, _, touched_paper = _net()(graph, adjacency=A)                # the paper's rule: any edge
    assert touched_paper[:, 1:].all() and not torch.equal(z_paper[:, 3:], graph.latents[:, 3:])
    one_box = _graph(m=2)                                                  # pusher + one box: the same rule
    A2 = torch.ones(2, 2, 2, dtype=torch.bool) & ~torch.eye(2, dtype=torch.bool)
    for a, b in zip(_net(pushed_only=True)(one_box, adjacency=A2), _net()(one_box, adjacency=A2), strict=True):
        assert torch.equal(a, b)


def test_still_distance_holds_the_nodes_the_gnn_barely_moves_at_inference_only():
    """Every box feels the pusher; the gate between the middle two of the boxes' planar updates keeps the smaller half
    exactly as they were and moves the rest as without it. Training (gradients on) is never gated."""
    graph = _graph(m=6)
    A = torch.zeros(2, 6, 6, dtype=torch.bool)
    A[:, 1:, 0] = True
    with torch.no_grad():
        z_free, c_free, _ = _net(message_steps=1)(graph, adjacency=A)
    step = (c_free - graph.centers)[:, 1:, :2].norm(dim=-1)                 # (2, 5) each box's planar update
    middle = step.flatten().sort().values[4:6]
    gate = float(middle.mean())                                             # halfway: clear of both
    with torch.no_grad():
        z, c, touched = _net(message_steps=1, still_distance=gate)(graph, adjacency=A)
    held = torch.cat([torch.zeros(2, 1, dtype=torch.bool), step < gate], 1)
    moving = torch.cat([torch.zeros(2, 1, dtype=torch.bool), step >= gate], 1)
    assert held.any() and moving.any() and touched[:, 1:].all()
    assert torch.equal(z[held], graph.latents[held]) and torch.equal(c[held], graph.centers[held])
    assert torch.equal(z[moving], z_free[moving]) and torch.equal(c[moving], c_free[moving])
    z_train, _, _ = _net(message_steps=1, still_distance=gate)(graph, adjacency=A)     # gradients on
    assert torch.allclose(z_train, z_free)
    for bad in (-0.001, float('nan'), float('inf')):
        with pytest.raises(ValueError, match='still_distance'):
            DynamicsConfig(still_distance=bad)


def test_controlled_node_is_held_fixed():
    graph = _graph()
    for adjacency in ('estimated', 'once', 'dense'):
        net = _net(adjacency=adjacency)
        A = torch.ones(2, 4, 4, dtype=torch.bool)
        z, c, _ = net(graph, adjacency=A, quasi_static=False)
        assert torch.equal(z[:, 0], graph.latents[:, 0]) and torch.equal(c[:, 0], graph.centers[:, 0])


def test_adjacency_fn_recomputed_every_message_passing_step():
    net = _net(message_steps=3)
    calls = []

    def fn(z, c, changed):
        calls.append(changed.clone())
        A = torch.zeros(z.shape[0], z.shape[1], z.shape[1], dtype=torch.bool)
        A[:, 1, 0] = True
        if len(calls) > 1:
            A[:, 2, 1] = True                               # node 1 moved into node 2 at step 1
        return A

    _, _, touched = net(_graph(), adjacency_fn=fn)
    assert len(calls) == 3
    assert calls[0][:, 0].all() and not calls[0][:, 1:].any()   # only the pusher changed before step 1
    assert calls[1][:, 1].all()
    assert touched[:, 2].all() and not touched[:, 3].any()


def test_tiny_training_lowers_the_loss():
    torch.manual_seed(0)
    net = _net()
    graph = _graph(B=32, seed=1)
    A = torch.zeros(32, 4, 4, dtype=torch.bool)
    A[:, 1, 0] = True
    # a made-up rule: node 1 moves by 1 cm along x when the pusher touches it
    target_c = graph.centers.clone()
    target_c[:, 1, 0] += 0.01
    weight = torch.zeros(32, 4)
    weight[:, 1:] = 1
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss, _ = one_step_loss(net, graph, A, graph.latents, target_c, weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss))
    assert losses[-1] < 0.2 * losses[0]


def test_dynamics_checkpoint_round_trip_and_errors(tmp_path):
    net = _net()
    path = save_dynamics(tmp_path / 'd.pt', net, {'steps': 3})
    back, extra = load_dynamics(path)
    assert extra['steps'] == 3
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), back.state_dict().values(), strict=True))
    once, _ = load_dynamics(path, adjacency='once')
    assert once.cfg.adjacency == 'once'
    with pytest.raises(CheckpointError, match='bad dynamics config'):
        load_dynamics(path, adjacency='sparse')
    with pytest.raises(CheckpointError, match='not a nerfdyn-dynamics'):
        load_dynamics(save_checkpoint(tmp_path / 'ae.pt', _tiny_ae()))


def _tiny_ae():
    from nerfdyn_model.autoencoder import CompositionalAutoencoder
    from nerfdyn_model.config import named_config

    torch.manual_seed(0)
    cfg = named_config('cpu_mlp', image_size=(32, 32), grid=(4, 8, 8), phi_channels=(4, 8, 8), phi_dense=(32,),
                       nerf_hidden=(32, 32), encoder_hidden=(16,), feature_dim=8, latent_dim=8, coord_features=8,
                       nerf_lift=16, samples_per_ray=8, rays_per_step=64)
    return CompositionalAutoencoder(cfg).eval()


@pytest.fixture
def world(model, frames):
    """A WorldModel on the tiny (untrained) autoencoder, with κ low enough that grids are not empty."""
    def make(cache: bool, **dyn) -> WorldModel:
        torch.manual_seed(1)
        net = PropagationNetwork(DynamicsConfig(latent_dim=model.cfg.latent_dim, hidden=(32, 32), edge_dim=16, **dyn))
        return WorldModel(model.eval(), net, cache=cache, kappa=0.3)
    return make


@pytest.mark.parametrize('adjacency', ['estimated', 'once', 'dense'])
def test_cached_equals_uncached(world, frames, adjacency):
    actions = np.array([[0.02, 0.0], [0.0, 0.02], [-0.014, 0.014], [0.02, 0.0]], np.float32)
    runs = []
    for cache in (True, False):
        wm = world(cache, adjacency=adjacency)
        states = wm.rollout(wm.encode_frame(frames[0]), actions)
        runs.append(states)
    for a, b in zip(*runs, strict=True):
        assert torch.equal(a.latents, b.latents) and torch.equal(a.centers, b.centers)
        assert torch.equal(a.occupancy, b.occupancy)
        assert torch.allclose(a.com, b.com, atol=1e-6)


@pytest.mark.parametrize(('rule', 'expected'), [({}, None), ({'dilate_pusher_only': True}, 'pusher'),
                                                ({'dilate_moved_only': True}, 'moved')])
def test_the_dilation_rules_grow_the_grids_of_the_pairs_they_name(world, frames, monkeypatch, rule, expected):
    """At each message-passing step the world model names the nodes whose pairs read dilated grids: all
    (None), the pusher's, or the boxes the step has moved so far (never the pusher)."""
    import nerfdyn_model.world_model as world_model

    seen = []

    def spy(occupancy, radius=0, dilated=None):
        seen.append(None if dilated is None else dilated.clone())
        return adjacency_from_occupancy(occupancy, radius, dilated)

    monkeypatch.setattr(world_model, 'adjacency_from_occupancy', spy)
    wm = world(True, inference_dilation=1, quasi_static=False, **rule)
    state = wm.encode_frame(frames[0])
    wm.step(state, (0.02, 0.0))
    a = state.pusher
    assert len(seen) == wm.dyn.cfg.message_steps and state.latents.shape[0] >= 3      # the pusher and boxes
    for step, mask in enumerate(seen):
        if expected is None:
            assert mask is None
        elif expected == 'pusher':
            assert mask[0, a] and mask.sum() == 1
        else:          # no box has moved before the first step; every box after it (quasi_static off)
            assert not mask[0, a] and (mask.sum() == 0 if step == 0 else mask.sum() == mask.shape[1] - 1)


def test_batch_step_equals_single_steps(world, frames):
    wm = world(True)
    s0 = wm.encode_frame(frames[0])
    actions = torch.tensor([[0.02, 0.0], [0.0, -0.02], [0.01, 0.01]])
    batch = wm.step_batch([s0, s0, s0], actions)
    for i in range(3):
        single = world(True).step(s0, actions[i].numpy())
        assert torch.allclose(batch[i].latents, single.latents, atol=1e-5)
        assert torch.equal(batch[i].occupancy, single.occupancy)


def test_step_moves_the_pusher_by_the_action(world, frames):
    wm = world(True)
    s0 = wm.encode_frame(frames[0])
    s1 = wm.step(s0, (0.02, -0.01))
    a = s0.pusher
    assert torch.allclose(s1.centers[a] - s0.centers[a], torch.tensor([0.02, -0.01, 0.0]), atol=1e-6)
    assert torch.allclose(s1.pusher_offset, torch.tensor([0.02, -0.01, 0.0]), atol=1e-6)
    # the memo serves a revisited offset without recomputing
    n = {k: len(v) for k, v in s0.pusher_model.memo.items()}
    wm.step(s0, (0.02, -0.01))
    assert {k: len(v) for k, v in s0.pusher_model.memo.items()} == n and n['latent'] >= 1


def test_pusher_occupancy_memo_stays_bounded_and_keeps_serving(world, frames):
    wm = world(True)
    s0 = wm.encode_frame(frames[0])
    pm = s0.pusher_model
    pm.max_occupancy_memo = 3
    offsets = torch.tensor([[0.001 * i, 0.0, 0.0] for i in range(6)])
    _, _, _, occ = wm.transformed_pusher(pm, offsets)
    assert len(pm.memo['occupancy']) == 3                       # the oldest were dropped

    def key(o, quantum):
        return tuple(torch.round(o / quantum).long().tolist())

    keys = [(key(o, wm.quantum), key(o, wm.latent_quantum)) for o in offsets]
    assert list(pm.memo['occupancy']) == keys[3:]
    _, _, _, again = wm.transformed_pusher(pm, offsets)        # dropped ones are decoded again, the same
    assert torch.equal(occ, again) and len(pm.memo['occupancy']) == 3


def test_sparse_inference_gives_the_dense_message_passing():
    """At inference the GNN computes only the edges into the nodes it updates; the step is the dense one (every
    pair, every node) to float rounding, with and without the quasi-static rule and with a padded graph."""
    torch.manual_seed(0)
    net = PropagationNetwork(DynamicsConfig(latent_dim=8, hidden=(32, 32), edge_dim=16)).eval()
    B, m = 6, 5
    z, c = torch.randn(B, m, 8), torch.randn(B, m, 3) * 0.05
    mask = torch.ones(B, m, dtype=torch.bool)
    mask[0, -1] = False
    graph = GraphState(z, c, torch.arange(B) % m, mask, c - 0.01)
    adjacency = torch.rand(B, m, m) < 0.3
    for quasi_static in (True, False):
        runs = []
        for sparse in (True, False):
            net.sparse_inference = sparse
            with torch.no_grad():
                runs.append(net(graph, adjacency=adjacency, quasi_static=quasi_static))
        (z1, c1, t1), (z2, c2, t2) = runs
        assert torch.allclose(z1, z2, atol=1e-6) and torch.allclose(c1, c2, atol=1e-8) and torch.equal(t1, t2)
        assert not torch.equal(z1, z)                                     # something moved
    net.sparse_inference = True
    z.requires_grad_(True)
    net(graph, adjacency=adjacency)[0].sum().backward()                 # with gradients: the dense path
    assert z.grad is not None


@pytest.mark.parametrize('limit', [8192, 2])
def test_node_memo_serves_repeated_objects_with_what_decoding_gives(world, frames, limit):
    """Children of one parent share the objects the pusher does not reach, so a batch of them repeats those
    objects' predicted states: the memo decodes each once, and the states are bit for bit those of decoding
    every object again, also when the memo is bounded below what one batch needs."""
    actions = torch.tensor([[0.02, 0.0], [0.0, -0.02], [0.02, 0.0], [-0.014, 0.014]])
    runs, decodes = [], []
    for memo in (True, False):
        wm = world(True)
        wm.node_memo = memo
        s0 = wm.encode_frame(frames[0])
        s0.pusher_model.max_occupancy_memo = limit
        children = wm.step_batch([s0] * len(actions), actions)
        runs.append(children + wm.step_batch(children, actions.flip(0)))
        decodes.append(wm.decoded_objects)
        if memo:
            assert 0 < len(s0.pusher_model.memo[('nodes', wm.kappa, False)]) <= limit
    assert decodes[0] < decodes[1]                                  # repeats were served, not decoded
    for a, b in zip(*runs, strict=True):
        assert torch.equal(a.latents, b.latents) and torch.equal(a.centers, b.centers)
        assert torch.equal(a.occupancy, b.occupancy) and torch.equal(a.com, b.com)


def test_warped_volume_equals_reprojected_transform(model, frames):
    """T(q) from the stored feature volume = T(q) from re-projecting the images, for voxel-sized shifts."""
    from nerfdyn_model.train_autoencoder import frame_tensors

    images, labels, proj, objs = frame_tensors(frames[0], 'cpu')
    enc = model.encoder
    state, volumes = enc.encode_with_volumes(images, labels, proj, objs)
    voxel = enc.voxel_size
    for shift in ([1, 0, 0], [0, -2, 0], [1, 1, 0]):
        q = torch.tensor([*(torch.tensor(shift, dtype=torch.float32) * voxel).tolist(), 0.0, 0.0, 0.0, 1.0])
        ref = enc.transformed(images, labels, proj, state, q)
        warped = enc.Phi(enc.warped_volumes(volumes, q[:3].expand(len(objs), 3)))
        # equal except where the shift brings in voxels from outside the grid (zero there in both)
        assert torch.allclose(warped, ref.latents, atol=1e-4), shift


def test_object_centered_world_model_pusher_latents_are_the_reprojected_ones(frames, make_config):
    """With ``phi_input='object_centered'`` the world model's T(q)[z_a] (stored volume, no warp) is
    the re-projected T(q) for any planar shift, not only voxel-sized ones."""
    from nerfdyn_model.autoencoder import CompositionalAutoencoder
    from nerfdyn_model.train_autoencoder import frame_tensors

    torch.manual_seed(0)
    model = CompositionalAutoencoder(make_config(phi_input='object_centered')).eval()
    images, labels, proj, objs = frame_tensors(frames[0], 'cpu')
    enc = model.encoder
    with torch.no_grad():
        state, volumes = enc.encode_with_volumes(images, labels, proj, objs)
        for shift in ([0.013, 0.0, 0.0], [-0.021, 0.034, 0.0]):
            q = torch.tensor([*shift, 0.0, 0.0, 0.0, 1.0])
            ref = enc.transformed(images, labels, proj, state, q)
            warped = enc.Phi(enc.warped_volumes(volumes, q[:3].expand(len(objs), 3)))
            torch.testing.assert_close(warped, ref.latents, atol=1e-5, rtol=1e-4)


def test_planar_warp_equals_the_trilinear_one(model):
    """The pusher's planar shifts take a 2-D grid_sample over the z planes: the same values as the
    trilinear grid_sample of the whole volume, for sub-voxel shifts and shifts that leave the grid."""
    import torch.nn.functional as F

    enc = model.encoder
    vol = torch.randn(1, 5, *enc.cfg.grid).expand(6, -1, -1, -1, -1)
    shifts = torch.tensor([[0.0, 0.0, 0.0], [0.003, -0.007, 0.0], [0.0125, 0.025, 0.0], [-0.061, 0.033, 0.0],
                           [0.19, -0.18, 0.0], [0.5, 0.0, 0.0]])
    lo, hi = torch.tensor(enc.cfg.workspace_min), torch.tensor(enc.cfg.workspace_max)
    grid = (enc.grid_points.unsqueeze(0) - shifts.view(-1, 1, 1, 1, 3) - lo) / (hi - lo) * 2 - 1
    trilinear = F.grid_sample(vol, grid, mode='bilinear', padding_mode='zeros', align_corners=False)
    planar = enc.warped_volumes(vol, shifts)
    assert torch.allclose(planar, trilinear, atol=1e-5) and torch.allclose(planar[0], vol[0], atol=1e-5)
    assert planar[5].abs().max() == 0                      # moved out of the workspace: nothing left


def test_train_dynamics_cli_lowers_loss(bag_root, tmp_path, model):
    from nerfdyn_model.train_dynamics import main

    ae_path = save_checkpoint(tmp_path / 'ae.pt', model)
    out = tmp_path / 'run'
    # --cache-only fills the cache (as parts of the bags would, one process each) and trains nothing
    rc = main(['--data', str(bag_root), '--out', str(out), '--autoencoder', str(ae_path), '--cache-only', '--quiet'])
    assert rc == 0 and not (out / 'dynamics.pt').exists()
    cached = sorted((tmp_path / 'latents' / bag_root.name).glob('*.npz'))
    assert cached
    stamps = [p.stat().st_mtime_ns for p in cached]

    # --rest-threshold: a box that moved less than the threshold is its own target; a moved one is untouched
    cfg = VARIANTS['full']
    plain = build_pairs(cached, model.cfg.grid, cfg.train_dilation, cfg.occupancy_threshold)
    held = build_pairs(cached, model.cfg.grid, cfg.train_dilation, cfg.occupancy_threshold, rest_threshold=0.004)
    free = plain.node_mask & (torch.arange(plain.node_mask.shape[1]) != plain.controlled[:, None])
    motion = (plain.target_centers - plain.start_centers)[..., :2].norm(dim=-1)
    rest, moved = free & (motion < 0.004), free & (motion >= 0.004)
    assert rest.any() and moved.any()
    assert torch.equal(held.target_centers[rest], plain.start_centers[rest])
    assert torch.equal(held.target_centers[moved], plain.target_centers[moved])
    assert torch.equal(held.target_latents[moved], plain.target_latents[moved])
    pusher = torch.arange(len(plain)), plain.controlled
    assert torch.equal(held.target_centers[pusher], plain.target_centers[pusher])
    rc = main(['--data', str(bag_root), '--out', str(out), '--autoencoder', str(ae_path), '--steps', '400',
               '--batch', '8', '--threads', '1', '--quiet', '--val-fraction', '0.01'])
    assert rc == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    hist = metrics['history']
    assert hist[-1]['train_loss'] < hist[0]['train_loss']
    _, extra = load_dynamics(out / "dynamics.pt")
    assert extra['steps'] == 400 and (out / 'loss.png').is_file()
    assert extra['autoencoder_weights_sha256'] == weights_digest(model)   # what pairing_mismatch checks
    assert (tmp_path / 'latents' / bag_root.name / 'cache.json').is_file()
    assert [p.stat().st_mtime_ns for p in cached] == stamps, 'the training run used the cache, encoded nothing'

    # fine-tuning on 3-step rollouts starts from those weights (its step-0 validation is the final one)
    tuned = tmp_path / 'tuned'
    rc = main(['--data', str(bag_root), '--out', str(tuned), '--autoencoder', str(ae_path), '--steps', '20',
               '--batch', '8', '--threads', '1', '--quiet', '--val-fraction', '0.01', '--init',
               str(out / 'dynamics.pt'), '--rollout-steps', '3', '--val-rollout-steps', '2'])
    assert rc == 0
    assert load_dynamics(tuned / 'dynamics.pt')[0].cfg.train_dilation == VARIANTS['full'].train_dilation == 1
    tuned_hist = json.loads((tuned / 'metrics.json').read_text())['history']
    assert tuned_hist[0]['step'] == 0
    assert tuned_hist[0]['val']['loss'] == pytest.approx(hist[-1]['val']['loss'], rel=1e-5)
    assert np.isfinite(tuned_hist[-1]['train_loss']) and tuned_hist[-1]['val']['rollout']['steps'] == 2
    _, extra = load_dynamics(tuned / 'dynamics.pt')
    assert extra['rollout_steps'] == 3 and extra['init'] == str(out / 'dynamics.pt')

    # --train-dilation overrides --init's: A read from undilated grids, the training pairs built that way
    undilated = tmp_path / 'undilated'
    rc = main(['--data', str(bag_root), '--out', str(undilated), '--autoencoder', str(ae_path), '--steps', '2',
               '--batch', '8', '--threads', '1', '--quiet', '--val-fraction', '0.01', '--init',
               str(out / 'dynamics.pt'), '--train-dilation', '0', '--val-rollout-steps', '0'])
    assert rc == 0
    net0, _ = load_dynamics(undilated / 'dynamics.pt')
    assert net0.cfg.train_dilation == 0 and net0.cfg.inference_dilation == 0
    assert json.loads((undilated / 'metrics.json').read_text())['config']['train_dilation'] == 0
    fewer = build_pairs(cached, model.cfg.grid, 0, cfg.occupancy_threshold)
    assert int(fewer.interacting.sum()) <= int(plain.interacting.sum())

    # --ema: dynamics.pt holds the weights' moving average, dynamics_last.pt the last step's; both validated
    averaged = tmp_path / 'averaged'
    rc = main(['--data', str(bag_root), '--out', str(averaged), '--autoencoder', str(ae_path), '--steps', '20',
               '--batch', '8', '--threads', '1', '--quiet', '--val-fraction', '0.01', '--init',
               str(out / 'dynamics.pt'), '--ema', '0.9'])
    assert rc == 0
    ema_net, ema_extra = load_dynamics(averaged / 'dynamics.pt')
    last_net, last_extra = load_dynamics(averaged / 'dynamics_last.pt')
    init_net, _ = load_dynamics(out / 'dynamics.pt')
    assert ema_extra['ema_decay'] == 0.9 and last_extra['ema_decay'] == 0.0
    ema_w, last_w, init_w = (torch.cat([p.flatten() for p in n.parameters()]) for n in (ema_net, last_net, init_net))
    assert not torch.equal(ema_w, last_w) and not torch.equal(ema_w, init_w)
    ema_metrics = json.loads((averaged / 'metrics.json').read_text())
    assert np.isfinite(ema_metrics['last_weights_val']['loss'])
    assert ema_metrics['last_weights_val']['loss'] != ema_metrics['final']['val']['loss']


def test_train_dynamics_validates_on_named_bags_and_never_trains_on_them(tmp_path, model):
    from nerfdyn_model.train_dynamics import main
    from nerfdyn_sim.datagen import DatagenConfig, generate

    root = tmp_path / 'bags'
    generate(DatagenConfig(out=str(root), num_objects=2, episodes=2, seed=3, width=32, height=32, max_steps=4),
             progress=False)
    ae_path = save_checkpoint(tmp_path / 'ae.pt', model)
    common = ['--autoencoder', str(ae_path), '--steps', '3', '--batch', '4', '--threads', '1', '--quiet',
              '--val-rollout-steps', '0', '--cache', str(tmp_path / 'cache')]
    out = tmp_path / 'run'
    assert main(['--data', str(root), '--val-data', str(root / 'episode_00001'), '--out', str(out), *common]) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['val_bags'] == ['episode_00001']
    _, extra = load_dynamics(out / 'dynamics.pt')
    assert extra['train_bags'] == 1
    # a validation bag outside --data, into a fresh cache (so its latents and occupancy are made here): all of
    # --data trains
    assert main(['--data', str(root / 'episode_00000'), '--val-data', str(root / 'episode_00001'),
                 '--out', str(tmp_path / 'run2'), *common, '--cache', str(tmp_path / 'cache2')]) == 0
    assert json.loads((tmp_path / 'run2' / 'metrics.json').read_text())['val_bags'] == ['episode_00001']
    assert load_dynamics(tmp_path / 'run2' / 'dynamics.pt')[1]['train_bags'] == 1
    # nothing left to train on: a clear error, no checkpoint
    assert main(['--data', str(root / 'episode_00001'), '--val-data', str(root / 'episode_00001'),
                 '--out', str(tmp_path / 'run3'), *common]) == 2
    assert not (tmp_path / 'run3' / 'dynamics.pt').exists()


def _chain_pairs(k: int = 8, m: int = 3) -> PairSet:
    """Three consecutive pairs of one episode (0 -> 1 -> 2), node 0 the pusher, all nodes touching."""
    g = torch.Generator().manual_seed(1)
    P = 3
    weight = torch.ones(P, m)
    weight[:, 0] = 0.0
    return PairSet(torch.randn(P, m, k, generator=g), torch.rand(P, m, 3, generator=g) * 0.1,
                   torch.randn(P, m, k, generator=g), torch.rand(P, m, 3, generator=g) * 0.1,
                   ~torch.eye(m, dtype=torch.bool).expand(P, m, m).clone(), weight,
                   torch.zeros(P, dtype=torch.long), torch.ones(P, m, dtype=torch.bool),
                   torch.rand(P, m, 3, generator=g) * 0.1, torch.tensor([1, 2, -1]))


def test_rollout_feeds_predictions_and_stops_at_the_episode_end():
    net = _net()
    pairs = _chain_pairs()
    start = torch.tensor([0, 1])
    one, _ = rollout_loss(net, pairs, start, 1)
    assert torch.allclose(one, one_step_loss(net, *pairs.batch(start))[0])
    steps = rollout(net, pairs, start, 3)
    # step 2 from pair 0 runs on pair 1 with its free nodes replaced by step 1's predictions
    g1, A1, *_ = pairs.batch(torch.tensor([1]))
    carried = carry_prediction(g1, steps[0][0][:1], steps[0][1][:1])
    assert torch.equal(carried.latents[0, 0], pairs.latents[1, 0])          # the pusher as observed
    assert torch.equal(carried.latents[0, 1:], steps[0][0][0, 1:])
    assert torch.equal(carried.start_centers[0, 1:], steps[0][1][0, 1:])
    z2, c2, _ = net(carried, adjacency=A1, quasi_static=False)
    assert torch.allclose(z2, steps[1][0][:1]) and torch.allclose(c2, steps[1][1][:1])
    # the chain from pair 1 ends after pair 2: its third step does not count
    weights = [s[4] for s in steps]
    assert weights[1][1].sum() > 0 and weights[2][1].sum() == 0 and weights[2][0].sum() > 0
    loss, parts = rollout_loss(net, pairs, start, 3)
    assert torch.isfinite(loss) and parts['center_mse_cm2'] >= 0
    loss.backward()
    assert all(p.grad is not None for p in net.parameters())
    with pytest.raises(ValueError, match='drift_shift'):
        rollout(net, pairs, start, 2, follow_drift=True)


def test_drifted_rollout_sees_the_contacts_where_the_model_put_the_objects():
    net = _net()
    pairs = _chain_pairs()
    P, m = pairs.adjacency.shape[:2]
    # every pair: all nodes touch as long as nobody drifts; a relative drift of a voxel or more parts them
    table = torch.zeros(P, m, m, 3, 3, dtype=torch.bool)
    table[..., 1, 1] = pairs.adjacency
    pairs.drift_adjacency, pairs.voxel_xy = table, (0.01, 0.01)
    idx = torch.tensor([1])
    assert torch.equal(drifted_adjacency(pairs, idx, pairs.centers[idx]), pairs.adjacency[idx])
    moved = pairs.centers[idx].clone()
    moved[0, 2, 1] += 0.012                                   # node 2 ran 1.2 cm ahead in y
    A = drifted_adjacency(pairs, idx, moved)[0]
    assert not A[2].any() and not A[:, 2].any() and A[0, 1] and A[1, 0]
    start = torch.tensor([0, 1])
    one, _ = rollout_loss(net, pairs, start, 1, follow_drift=True)   # the first step has no drift yet
    assert torch.allclose(one, rollout_loss(net, pairs, start, 1)[0])
    # later steps use the drifted A: the carried predictions drift from the observed centers
    steps = rollout(net, pairs, start, 2, follow_drift=True)
    g1, _, *_ = pairs.batch(torch.tensor([1]))
    carried = carry_prediction(g1, steps[0][0][:1], steps[0][1][:1])
    A1 = drifted_adjacency(pairs, torch.tensor([1]), carried.centers)
    z2, c2, _ = net(carried, adjacency=A1, quasi_static=False)
    assert torch.allclose(z2, steps[1][0][:1]) and torch.allclose(c2, steps[1][1][:1])


def test_latent_lattice_matches_exact_transform_on_shipped_model(bag):
    """T(q) with the latent on a 1 cm offset lattice = the exact warp (occupancy IoU), shipped model."""
    from nerfdyn_model.checkpoint import default_checkpoint, load_checkpoint
    from nerfdyn_model.data import load_scene_frames

    ae, _ = load_checkpoint(default_checkpoint())
    frame = load_scene_frames([bag], ae.cfg, progress=False)[0]
    exact = WorldModel(ae, latent_quantum=1e-3, kappa=20.0)
    lattice = WorldModel(ae, latent_quantum=0.01, kappa=20.0)
    state = exact.encode_frame(frame)
    offsets = torch.tensor(np.random.default_rng(0).uniform(-0.08, 0.08, (12, 3)) * [1, 1, 0], dtype=torch.float32)
    _, c1, _, o1 = exact.transformed_pusher(state.pusher_model, offsets)
    state.pusher_model.memo.clear()
    _, c2, _, o2 = lattice.transformed_pusher(state.pusher_model, offsets)
    assert torch.equal(c1, c2)                                # the center moves exactly in both
    iou = (o1 & o2).flatten(1).sum(1).float() / (o1 | o2).flatten(1).sum(1).clamp(min=1).float()
    assert o1.flatten(1).sum(1).min() > 0 and iou.mean() > 0.95


def test_place_pusher_puts_its_center_of_mass_where_asked_and_keeps_the_objects(bag):
    """place_pusher on the shipped model: the pusher's CoM lands within half a voxel of the requested xy on
    each axis, the other nodes are untouched, and a step from the placed state moves the pusher on from there.

    The CoM is the mean of the occupied voxels of a binary grid (1.25 cm in xy), so it moves in steps as the
    pusher is shifted: half a voxel is the resolution of the representation (measured with the fourth-cycle
    model over 40 random targets: at most 4.0 mm, 2.2 mm on average along y)."""
    from nerfdyn_model.checkpoint import default_checkpoint, default_dynamics_checkpoint
    from nerfdyn_model.data import load_scene_frames

    wm = WorldModel.load(default_checkpoint(), default_dynamics_checkpoint('full'))
    frame = load_scene_frames([bag], wm.cfg, progress=False)[0]
    state = wm.encode_frame(frame)
    a = state.pusher
    target = state.com[a, :2].numpy() + np.array([0.03, -0.02])
    placed = wm.place_pusher(state, target)
    half_voxel = 0.5 * wm.ae.encoder.voxel_size[:2].numpy()           # x, y
    assert np.all(np.abs(placed.com[a, :2].numpy() - target) <= half_voxel)
    others = [i for i in range(len(state.labels)) if i != a]
    assert torch.equal(placed.latents[others], state.latents[others])
    assert torch.equal(placed.com[others], state.com[others])
    template = wm.encode_frame(frame).pusher_model                   # a latent from another observation
    again = wm.place_pusher(state, target, template)
    assert again.pusher_model is template and np.all(np.abs(again.com[a, :2].numpy() - target) <= half_voxel)
    moved = wm.step(placed, (0.02, 0.0))
    assert np.all(np.abs(moved.com[a, :2].numpy() - (target + [0.02, 0.0])) <= half_voxel)


def test_footprint_radii_of_the_shipped_model_match_the_boxes(bag):
    """The occupancy footprints of the shipped model are plausible: the pusher's (a 1.5 cm radius
    cylinder) 0.5–3 cm and smaller than every box's; boxes (sides 3–8 cm) 1.5–7 cm."""
    from nerfdyn_model.checkpoint import default_checkpoint
    from nerfdyn_model.data import load_scene_frames

    wm = WorldModel.load(default_checkpoint(), None)
    frame = load_scene_frames([bag], wm.cfg, progress=False)[0]
    state = wm.encode_frame(frame)
    radii = wm.footprint_radii(state)
    a = state.pusher
    boxes = [i for i in range(len(radii)) if i != a]
    assert 0.005 < radii[a] < 0.03
    assert all(radii[a] < radii[i] for i in boxes)
    assert all(0.015 < radii[i] < 0.07 for i in boxes)             # the pusher's may be under 1.5 cm


def test_the_volume_decoders_fast_path_predicts_what_the_plain_path_does(frames, make_config):
    """The planner's occupancy through the phase convolution and channels-last layers: the same rollout
    (occupancy, centers) as the plain transposed convolutions, so LS-RRT grows the same tree."""
    from nerfdyn_model.autoencoder import CompositionalAutoencoder

    torch.manual_seed(0)
    ae = CompositionalAutoencoder(make_config(decoder='volume', volume_channels=(8, 4), volume_grid=(8, 8, 8))).eval()
    plain = WorldModel(ae)
    ae.nerf.fast_path = False
    s0 = plain.encode_frame(frames[0])
    sigma = ae.densities(s0.objects(), plain.grid_points)
    kappa = float(sigma[sigma > 0].median())          # a threshold that the decoded values decide
    actions = np.array([[0.02, 0.0], [0.0, 0.02], [-0.014, 0.014], [0.02, 0.0]], np.float32)
    runs = []
    for fast in (True, False):
        ae.nerf.fast_path = fast
        torch.manual_seed(1)
        net = PropagationNetwork(DynamicsConfig(latent_dim=ae.cfg.latent_dim, hidden=(32, 32), edge_dim=16))
        wm = WorldModel(ae, net, kappa=kappa)
        runs.append(wm.rollout(wm.encode_frame(frames[0]), actions))
        with torch.no_grad():
            runs[-1].append(ae.densities(s0.objects(), plain.grid_points))
    torch.testing.assert_close(runs[0].pop(), runs[1].pop(), rtol=1e-4, atol=1e-4)
    assert runs[0][0].occupancy.any() and not runs[0][0].occupancy.all()
    for a, b in zip(*runs, strict=True):
        assert torch.equal(a.occupancy, b.occupancy)
        assert torch.allclose(a.latents, b.latents, atol=1e-5) and torch.allclose(a.com, b.com, atol=1e-6)


def test_an_object_centered_pusher_gets_one_latent_and_one_decoded_volume(frames, make_config):
    """With Φ reading the pusher's own grid, every offset has the encoded latent, and its occupancy is the
    one decoded density volume read at the moved grid: what decoding the latent at each offset gives."""
    from nerfdyn_model.autoencoder import CompositionalAutoencoder

    torch.manual_seed(0)
    ae = CompositionalAutoencoder(make_config(decoder='volume', volume_channels=(8, 4), volume_grid=(8, 8, 8),
                                              phi_input='object_centered')).eval()
    s0 = WorldModel(ae).encode_frame(frames[0])
    sigma = ae.densities(s0.objects(), ae.encoder.grid_points.reshape(-1, 3))
    wm = WorldModel(ae, kappa=float(sigma[sigma > 0].median()))
    s0 = wm.encode_frame(frames[0])
    pm = s0.pusher_model
    offsets = torch.tensor([[0.004 * i, -0.003 * i, 0.0] for i in range(12)])
    z, centers, boxes, occ = wm.transformed_pusher(pm, offsets)
    assert len(pm.memo['latent']) == 1 and pm.memo['density_volume'].shape[0] == 1
    assert torch.allclose(z, ae.encoder.Phi(pm.volume).expand(len(offsets), -1), atol=1e-6)
    assert torch.equal(occ, wm.decode_occupancy(z, centers, boxes))       # each latent decoded on its own
    assert occ.any() and not torch.equal(occ[0], occ[-1])                 # the grid moved with the pusher


def test_windowed_occupancy_equals_reading_the_whole_grid(frames, make_config):
    """The volume decoder's occupancy read in each hull box's window of X_h is the full grid's, bit for bit,
    also for boxes that reach past the workspace or lie outside it."""
    from nerfdyn_model.autoencoder import CompositionalAutoencoder

    torch.manual_seed(0)
    ae = CompositionalAutoencoder(make_config(decoder='volume', volume_channels=(8, 4), volume_grid=(8, 8, 8))).eval()
    s0 = WorldModel(ae).encode_frame(frames[0])
    sigma = ae.densities(s0.objects(), ae.encoder.grid_points.reshape(-1, 3))
    wm = WorldModel(ae, kappa=float(sigma[sigma > 0].median()))
    assert wm._windowed
    shifts = torch.tensor([[0.0, 0.0, 0.0], [0.03, -0.02, 0.0], [0.4, 0.0, 0.0], [5.0, 5.0, 0.0]])
    latents = s0.latents[:1].expand(len(shifts), -1) + 0.1 * torch.randn(len(shifts), s0.latents.shape[1])
    centers = s0.centers[:1] + shifts
    boxes = s0.boxes[:1] + shifts.unsqueeze(1)
    windowed = wm.decode_occupancy(latents, centers, boxes)
    wm._windowed = False
    full = wm.decode_occupancy(latents, centers, boxes)
    assert torch.equal(windowed, full)
    assert full[:2].any() and not full[3].any()


def test_quasi_static_rollout_holds_what_no_edge_reaches():
    net = _net()
    pairs = _chain_pairs()
    pairs.adjacency[:, 2, :] = False                           # node 2 touches nothing in any pair
    pairs.adjacency[:, :, 2] = False
    start = torch.tensor([0])
    held = rollout(net, pairs, start, 3, quasi_static=True)
    free = rollout(net, pairs, start, 3)
    assert torch.equal(held[0][0][0, 2], pairs.latents[0, 2])  # held at its input, as inference does
    assert torch.equal(held[2][0][0, 2], pairs.latents[0, 2])  # for the whole rollout
    assert not torch.equal(free[0][0][0, 2], pairs.latents[0, 2])
    assert not torch.equal(held[0][0][0, 1], pairs.latents[0, 1])   # node 1 touches the pusher: it moves
    loss, _ = rollout_loss(net, pairs, start, 3, quasi_static=True)
    loss.backward()


def _moving_pairs(moves_cm: list[list[float]], k: int = 8) -> PairSet:
    """One pair per row of ``moves_cm``: node 0 the pusher (moves 5 cm, weight 0), node i ≥ 1 a box moving
    that many cm in x; every node touching every other."""
    P, m = len(moves_cm), len(moves_cm[0]) + 1
    centers = torch.zeros(P, m, 3)
    centers[:, :, 0] = torch.arange(m) * 0.1
    target = centers.clone()
    target[:, 0, 0] += 0.05
    target[:, 1:, 0] += torch.tensor(moves_cm) / 100
    weight = torch.ones(P, m)
    weight[:, 0] = 0.0
    g = torch.Generator().manual_seed(2)
    return PairSet(torch.randn(P, m, k, generator=g), centers, torch.randn(P, m, k, generator=g), target,
                   ~torch.eye(m, dtype=torch.bool).expand(P, m, m).clone(), weight,
                   torch.zeros(P, dtype=torch.long), torch.ones(P, m, dtype=torch.bool), centers.clone(),
                   torch.full((P,), -1))


def test_moved_count_counts_boxes_not_the_pusher():
    pairs = _moving_pairs([[0.0, 0.0], [2.0, 0.2], [2.0, 3.0], [0.6, 0.4]])
    assert pairs.moved_count(0.005).tolist() == [0, 1, 2, 1]
    assert pairs.moved(0.005).tolist() == [False, True, True, True]
    assert pairs.moved_count(0.01).tolist() == [0, 1, 2, 0]


def test_draw_batch_shares_and_empty_pools():
    from nerfdyn_model.train_dynamics import _draw_batch

    pushed, chains, calm = torch.tensor([1, 2, 3]), torch.tensor([3]), torch.tensor([0, 4])
    torch.manual_seed(0)
    idx = _draw_batch(100, pushed, calm, 0.5, ((chains, 0.2),))
    assert len(idx) == 100
    assert (idx[:20] == 3).all()                                   # the chain share first
    assert set(idx[20:50].tolist()) <= {1, 2, 3} and set(idx[50:].tolist()) <= {0, 4}
    # no special pool, or special shares of 0, draw what the plain push/calm split draws, same random numbers
    torch.manual_seed(5)
    b = torch.cat([pushed[torch.randint(3, (8,))], calm[torch.randint(2, (8,))]])
    for special in ((), ((chains, 0.0), (pushed[:1], 0.0))):
        torch.manual_seed(5)
        assert torch.equal(_draw_batch(16, pushed, calm, 0.5, special), b)
    # no chains recorded: their share goes to the pushes; no calm pairs: the calm share too
    idx = _draw_batch(10, pushed, calm, 0.5, ((chains[:0], 0.3),))
    assert len(idx) == 10 and set(idx[:5].tolist()) <= {1, 2, 3} and set(idx[5:].tolist()) <= {0, 4}
    idx = _draw_batch(10, pushed, calm[:0], 0.5, ((chains, 0.3),))
    assert len(idx) == 10 and set(idx.tolist()) <= {1, 2, 3}
    # two special pools take their shares in order, the plain pushes what is left of the push share
    idx = _draw_batch(20, pushed, calm, 0.5, ((chains, 0.1), (torch.tensor([2]), 0.25)))
    assert (idx[:2] == 3).all() and (idx[2:7] == 2).all()
    assert set(idx[7:10].tolist()) <= {1, 2, 3} and set(idx[10:].tolist()) <= {0, 4}


def test_travel_is_the_farthest_box_motion_over_the_next_steps():
    pairs = _moving_pairs([[2.0, 0.0], [3.0, 0.0], [0.0, 1.0]])     # one episode of three steps
    for i in (1, 2):    # each pair starts where the one before ended
        offset = pairs.target_centers[i - 1] - pairs.centers[i]
        pairs.centers[i] += offset
        pairs.target_centers[i] += offset
    pairs.next_pair = torch.tensor([1, 2, -1])
    cm = lambda steps: (pairs.travel(steps) * 100).tolist()      # noqa: E731
    assert cm(1) == pytest.approx([2.0, 3.0, 1.0])                  # the pusher (weight 0) never counts
    assert cm(2) == pytest.approx([5.0, 3.0, 1.0])                  # the last pair: the episode ends
    assert cm(3)[0] == pytest.approx(5.0)
    pairs.weight[2, 1] = 0.0                                         # box 1 unseen at the chain's end
    assert cm(3)[0] == pytest.approx(1.0)


def test_validation_reports_chain_steps_apart():
    from nerfdyn_model.train_dynamics import validate

    pairs = _moving_pairs([[2.0, 0.0], [2.0, 3.0], [0.0, 0.0]])
    v = validate(_net(), pairs)
    assert v['moved_nodes'] == 3 and v['chain_nodes'] == 2          # both boxes of the second pair
    assert v['chain_center_error_still_baseline_cm'] == pytest.approx(2.5, abs=1e-4)
    assert np.isfinite(v['chain_center_error_cm'])


@pytest.mark.parametrize(('shares', 'message'), [
    (['--chain-share', '0.6', '--push-share', '0.5'], '--chain-share must be'),
    (['--push-share', '1.5'], '--push-share must be'),
    (['--chain-share', '-0.1'], '--chain-share must be'),
    (['--chain-share', '0.25', '--long-push-share', '0.3'], '--long-push-share must be'),
    (['--long-push-share', '0.25', '--long-push-distance', '0'], '--long-push-distance must be'),
    (['--train-dilation', '-1'], '--train-dilation must be')])
def test_train_dynamics_rejects_shares_out_of_range(tmp_path, shares, message, capsys):
    from nerfdyn_model.train_dynamics import main

    with pytest.raises(SystemExit) as exc:
        main(['--data', str(tmp_path), '--out', str(tmp_path / 'run'), *shares])
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_weight_average_moves_a_share_towards_the_trained_weights():
    from nerfdyn_model.train_dynamics import update_average

    net, averaged = PropagationNetwork(VARIANTS['full']), PropagationNetwork(VARIANTS['full'])
    before = [p.detach().clone() for p in averaged.parameters()]
    update_average(averaged, net, 0.75)
    for a, b, p in zip(averaged.parameters(), before, net.parameters(), strict=True):
        assert torch.allclose(a, 0.75 * b + 0.25 * p, atol=1e-6)
    for a, b in zip(averaged.buffers(), net.buffers(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize('decay', ['1.0', '-0.5'])
def test_train_dynamics_rejects_an_ema_decay_out_of_range(tmp_path, decay, capsys):
    from nerfdyn_model.train_dynamics import main

    with pytest.raises(SystemExit) as exc:
        main(['--data', str(tmp_path), '--out', str(tmp_path / 'run'), '--ema', decay])
    assert exc.value.code == 2 and '--ema' in capsys.readouterr().err
