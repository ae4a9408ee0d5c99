"""``train_dynamics``: train the GNN latent dynamics on encoded training bags (paper Appendix C).

1. Every frame of every bag is encoded once by the autoencoder (cached under ``--cache``, rebuilt if
   the autoencoder changes), and each object's occupancy grid [σ(X_h, z) > κ] decoded once (cached too).
2. Training pairs (t, t+1): the pusher's node is its encoding at t+1 (no action labels needed), the
   other nodes their encodings at t; targets are the encodings at t+1; A comes from the occupancy
   grids (the pusher's at t+1) dilated by a box kernel, constant within the step.
3. Adam on the one-step MSE (normalised latents + centers in cm), or with ``--rollout-steps K`` on the
   mean MSE of K-step rollouts (a departure from the paper, measured: see ``rollout_loss``).
   ``--init`` starts from a trained checkpoint (fine-tuning). ``--ema D`` validates and writes an
   exponential moving average of the weights (decay D per step) instead of the last step's weights.
   Writes ``--out``/dynamics.pt, metrics.json and a loss curve PNG.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from nerfdyn_common.clean_stop import stops_cleanly, write_text_atomic
from nerfdyn_model.checkpoint import (
    CheckpointError,
    default_checkpoint,
    load_checkpoint,
    load_dynamics,
    pairing_mismatch,
    save_dynamics,
    weights_digest,
)
from nerfdyn_model.data import find_bags
from nerfdyn_model.dynamics import (
    DynamicsConfig,
    GraphState,
    PropagationNetwork,
    adjacency_after_drift,
    adjacency_from_occupancy,
    carry_prediction,
    drift_adjacency_table,
    one_step_loss,
    prediction_loss,
)
from nerfdyn_model.latent_cache import LatentEpisode, build_cache
from nerfdyn_model.world_model import WorldModel

VARIANTS = {'full': DynamicsConfig(name='full'),
            'dense': DynamicsConfig(name='dense', adjacency='dense', quasi_static=False)}


def occupancy_path(npz: Path, kappa: float) -> Path:
    return npz.with_name(f'{npz.stem}.occ_k{kappa:g}.npy')


@torch.no_grad()
def cache_occupancy(model: WorldModel, paths: list[Path], progress: bool = True) -> None:
    """Decode each cached frame's occupancy grids once: ``<bag>.occ.npy`` = packed bits (T, m, D*H*W)."""
    for p in tqdm(paths, desc='occupancy', unit='bag', disable=not progress):
        out = occupancy_path(p, model.kappa)
        if out.is_file():
            continue
        ep = LatentEpisode.load(p)
        T, m = ep.latents.shape[:2]
        occ = model.decode_occupancy(torch.from_numpy(ep.latents.reshape(T * m, -1)),
                                     torch.from_numpy(ep.centers.reshape(T * m, 3)),
                                     torch.from_numpy(ep.boxes.reshape(T * m, 2, 3)))
        tmp = out.with_suffix('.tmp.npy')
        np.save(tmp, np.packbits(occ.reshape(T, m, -1).numpy(), axis=-1))
        os.replace(tmp, out)


def load_occupancy(npz: Path, grid: tuple[int, int, int], kappa: float) -> np.ndarray:
    """(T, m, D, H, W) bool."""
    bits = np.load(occupancy_path(npz, kappa))
    n = int(np.prod(grid))
    return np.unpackbits(bits, axis=-1, count=n).astype(bool).reshape(*bits.shape[:2], *grid)


@dataclass
class PairSet:
    """Training pairs padded to M nodes.

    Attributes:
        latents/centers: (P, M, k)/(P, M, 3) inputs (the pusher already at t+1); target_*: at t+1;
        start_centers: (P, M, 3) every node at t (the pusher before its motion).
        adjacency: (P, M, M) bool (dilated, constant within the step); weight: (P, M) loss weights;
        controlled: (P,) the pusher's node; node_mask: (P, M).
        next_pair: (P,) long, the pair (t+1, t+2) of the same episode, -1 where there is none.
        drift_adjacency: (P, M, M, 2S+1, 2S+1) bool or None, A for relative xy drifts of up to S voxels
            (:func:`~nerfdyn_model.dynamics.drift_adjacency_table`); voxel_xy: (x, y) voxel size in m.
    """

    latents: Tensor
    centers: Tensor
    target_latents: Tensor
    target_centers: Tensor
    adjacency: Tensor
    weight: Tensor
    controlled: Tensor
    node_mask: Tensor
    start_centers: Tensor
    next_pair: Tensor
    drift_adjacency: Tensor | None = None
    voxel_xy: tuple[float, float] = (0.0, 0.0)

    def __len__(self) -> int:
        return self.latents.shape[0]

    def batch(self, idx: Tensor) -> tuple[GraphState, Tensor, Tensor, Tensor, Tensor]:
        return (GraphState(self.latents[idx], self.centers[idx], self.controlled[idx], self.node_mask[idx],
                           self.start_centers[idx]),
                self.adjacency[idx], self.target_latents[idx], self.target_centers[idx], self.weight[idx])

    @property
    def interacting(self) -> Tensor:
        """(P,) bool: pairs where some free node has an incoming edge."""
        return (self.adjacency & (self.weight > 0).unsqueeze(2)).flatten(1).any(1)

    def chain(self, start: Tensor, steps: int) -> tuple[list[Tensor], list[Tensor]]:
        """The pairs of ``steps`` consecutive steps from each start pair (B,): per step the pair indices
        (B,) and whether the chain is still inside its episode (B,) bool (past its end the index stays on
        the episode's last pair)."""
        idx, alive = start, torch.ones(len(start), dtype=torch.bool)
        indices, alives = [], []
        for _ in range(steps):
            indices.append(idx)
            alives.append(alive)
            nxt = self.next_pair[idx]
            alive = alive & (nxt >= 0)
            idx = torch.where(nxt >= 0, nxt, idx)
        return indices, alives

    def moved_nodes(self, threshold: float) -> Tensor:
        """(P, M) bool: the free nodes whose encoded centers move more than ``threshold`` m in xy (read off
        the encodings, no labels)."""
        d = (self.target_centers - self.centers)[..., :2].norm(dim=-1)
        return (d > threshold) & (self.weight > 0)

    def moved_count(self, threshold: float) -> Tensor:
        """(P,) long: how many free nodes move more than ``threshold`` m in xy."""
        return self.moved_nodes(threshold).sum(1)

    def travel(self, steps: int) -> Tensor:
        """(P,) the farthest xy distance (m) a free node's encoded center goes over the ``steps`` pairs from
        each pair on (fewer where the episode ends first): how long a push the start sees."""
        indices, _ = self.chain(torch.arange(len(self)), steps)
        last = indices[-1]
        d = (self.target_centers[last] - self.centers)[..., :2].norm(dim=-1)
        return torch.where((self.weight > 0) & (self.weight[last] > 0), d, torch.zeros_like(d)).amax(1)

    def moved(self, threshold: float) -> Tensor:
        """(P,) bool: pairs where some free node moves more than ``threshold`` m in xy (a push happened)."""
        return self.moved_count(threshold) > 0



def build_pairs(paths: list[Path], grid: tuple[int, int, int], dilation: int, kappa: float,
                rest_threshold: float = 0.0, drift_shift: int = 0,
                voxel_xy: tuple[float, float] = (0.0, 0.0)) -> PairSet:
    """Pairs (t, t+1) of every bag in ``paths``.

    ``drift_shift`` > 0 also tabulates A for relative drifts of up to that many voxels of size
    ``voxel_xy`` (m), for rollouts whose adjacency follows the model's own predictions.

    ``rest_threshold`` > 0 (m): a free node whose encoded center moves less than this in xy gets its own
    encoding at t as the target (rest means no motion; the encoder's frame-to-frame jitter is not a motion
    the GNN should learn). Validation pairs keep the encodings at t+1."""
    rows, keys = [], []
    for e, p in enumerate(paths):
        ep = LatentEpisode.load(p)
        a = ep.pusher_index
        if a < 0 or len(ep) < 2:
            continue
        occ = torch.from_numpy(load_occupancy(p, grid, kappa))
        for t in range(len(ep) - 1):
            if not (ep.visible[t, a] and ep.visible[t + 1, a]):
                continue
            z, c = ep.latents[t].copy(), ep.centers[t].copy()
            z[a], c[a] = ep.latents[t + 1, a], ep.centers[t + 1, a]
            o = occ[t].clone()
            o[a] = occ[t + 1, a]
            w = (ep.visible[t] & ep.visible[t + 1]).astype(np.float32)
            w[a] = 0.0
            tz, tc = ep.latents[t + 1], ep.centers[t + 1]
            if rest_threshold > 0:
                rest = np.linalg.norm(tc[:, :2] - ep.centers[t][:, :2], axis=1) < rest_threshold
                rest[a] = False
                tz, tc = np.where(rest[:, None], ep.latents[t], tz), np.where(rest[:, None], ep.centers[t], tc)
            rows.append((z, c, tz, tc, o, w, a, ep.centers[t]))
            keys.append((e, t))
    if not rows:
        raise ValueError('no training pairs (bags without a pusher or with single frames?)')
    M = max(r[0].shape[0] for r in rows)
    P, k = len(rows), rows[0][0].shape[1]

    def pad(x, shape):
        out = np.zeros(shape, np.float32)
        out[:len(x)] = x
        return out

    lat = torch.from_numpy(np.stack([pad(r[0], (M, k)) for r in rows]))
    cen = torch.from_numpy(np.stack([pad(r[1], (M, 3)) for r in rows]))
    tl = torch.from_numpy(np.stack([pad(r[2], (M, k)) for r in rows]))
    tc = torch.from_numpy(np.stack([pad(r[3], (M, 3)) for r in rows]))
    weight = torch.from_numpy(np.stack([pad(r[5], (M,)) for r in rows]))
    mask = torch.from_numpy(np.stack([pad(np.ones(len(r[0])), (M,)) for r in rows]) > 0)
    adjacency = torch.zeros(P, M, M, dtype=torch.bool)
    drift = torch.zeros(P, M, M, 2 * drift_shift + 1, 2 * drift_shift + 1, dtype=torch.bool) if drift_shift else None
    for i in range(0, P, 512):
        chunk = rows[i:i + 512]
        occ = torch.zeros(len(chunk), M, *grid, dtype=torch.bool)
        for j, r in enumerate(chunk):
            occ[j, :len(r[4])] = r[4]
        if drift is None:
            adjacency[i:i + len(chunk)] = adjacency_from_occupancy(occ, dilation)
        else:   # the table's zero-drift entry is A itself
            drift[i:i + len(chunk)] = drift_adjacency_table(occ, dilation, drift_shift)
            adjacency[i:i + len(chunk)] = drift[i:i + len(chunk), ..., drift_shift, drift_shift]
    controlled = torch.tensor([r[6] for r in rows], dtype=torch.long)
    start = torch.from_numpy(np.stack([pad(r[7], (M, 3)) for r in rows]))
    where = {k: i for i, k in enumerate(keys)}
    next_pair = torch.tensor([where.get((e, t + 1), -1) for e, t in keys], dtype=torch.long)
    return PairSet(lat, cen, tl, tc, adjacency, weight, controlled, mask, start, next_pair, drift,
                   voxel_xy)


def drifted_adjacency(pairs: PairSet, idx: Tensor, centers: Tensor) -> Tensor:
    """(B, M, M) A of pairs ``idx`` with the nodes where a rollout has put them (``centers`` (B, M, 3) m):
    the observed grids moved by each node's drift from its observed center, rounded to voxels."""
    drift = (centers - pairs.centers[idx])[..., :2] / centers.new_tensor(pairs.voxel_xy)
    offsets = torch.round(drift).long().flip(-1)                                    # (x, y) -> (dy, dx)
    return adjacency_after_drift(pairs.drift_adjacency[idx], offsets)


def rollout(net: PropagationNetwork, pairs: PairSet, start: Tensor, steps: int,
            follow_drift: bool = False, quasi_static: bool = False) -> list[tuple]:
    """Roll the GNN out over ``steps`` consecutive pairs from each start pair, feeding its own predictions.

    The pusher follows its encodings (as T(q) follows the commands at inference); A at each step is the
    observed one, dilated (constant within the step, as in one-step training), or with ``follow_drift``
    (needs ``pairs.drift_adjacency``) the observed grids moved to where the rollout has put each node:
    at inference A comes from the predicted scene, so a box the model pushed too far loses its contact
    with the pusher, which training on the observed A never shows. ``quasi_static`` holds nodes without
    an incoming edge, as inference does (the one-step stage trains every node, so that it learns rest).
    A chain that reaches its episode's end stops counting.
    Returns per step (z, c, target_latents, target_centers, weight) with weight 0 past a chain's end.
    """
    if follow_drift and pairs.drift_adjacency is None:
        raise ValueError('follow_drift needs pairs built with drift_shift > 0')
    out: list[tuple] = []
    for idx, alive in zip(*pairs.chain(start, steps), strict=True):
        graph, A, tl, tc, w = pairs.batch(idx)
        if out:
            graph = carry_prediction(graph, *out[-1][:2])
            if follow_drift:
                A = drifted_adjacency(pairs, idx, graph.centers)
        z, c, _ = net(graph, adjacency=A, quasi_static=quasi_static)
        out.append((z, c, tl, tc, w * alive.unsqueeze(1)))
    return out


def rollout_loss(net: PropagationNetwork, pairs: PairSet, start: Tensor, steps: int,
                 follow_drift: bool = False, quasi_static: bool = False) -> tuple[Tensor, dict]:
    """Mean :func:`prediction_loss` over a ``steps``-step rollout (``steps=1``: the one-step loss).

    Why: one-step training never shows the GNN a pusher that has sunk into a box because the box was
    moved too little the step before, so its rollouts lag (boxes moved ~0.6x their true displacement
    over 10 steps). Trained on its own rollouts it learns to catch up."""
    losses, parts = [], []
    for z, c, tl, tc, w in rollout(net, pairs, start, steps, follow_drift, quasi_static):
        loss, p = prediction_loss(net, z, c, tl, tc, w)
        losses.append(loss)
        parts.append(p)
    return torch.stack(losses).mean(), {k: sum(p[k] for p in parts) / steps for k in parts[0]}


@torch.no_grad()
def validate_rollout(net: PropagationNetwork, pairs: PairSet, steps: int, threshold: float = 0.01,
                     batch: int = 512) -> dict:
    """Center error (cm) after a ``steps``-step rollout from every start pair with a full chain, over the
    nodes whose encoded center moved more than ``threshold`` m in xy along it, and 'stay still'; and over
    the boxes that stayed (the drift of boxes at rest, which the open-loop CoM error also counts)."""
    net.eval()
    _, alive = pairs.chain(torch.arange(len(pairs)), steps)
    starts = alive[-1].nonzero()[:, 0]
    err, still, rest = [], [], []
    for i in range(0, len(starts), batch):
        s = starts[i:i + batch]
        _, c, _, tc, w = rollout(net, pairs, s, steps)[-1]
        c0 = pairs.centers[s]
        moved = ((tc - c0)[..., :2].norm(dim=-1) > threshold) & (w > 0)
        err.append(((c - tc).norm(dim=-1) * 100)[moved])
        still.append(((c0 - tc).norm(dim=-1) * 100)[moved])
        rest.append(((c - tc).norm(dim=-1) * 100)[~moved & (w > 0)])
    net.train()
    e, st, r = (torch.cat(x) if x else torch.zeros(0) for x in (err, still, rest))
    return {'steps': steps, 'starts': len(starts), 'moved_nodes': len(e),
            'moved_center_error_cm': float(e.mean()) if len(e) else float('nan'),
            'moved_center_error_still_baseline_cm': float(st.mean()) if len(st) else float('nan'),
            'rest_nodes': len(r), 'rest_center_error_cm': float(r.mean()) if len(r) else float('nan')}


@torch.no_grad()
def validate(net: PropagationNetwork, pairs: PairSet, batch: int = 1024) -> dict:
    """Mean loss over pairs, and the center error (cm) of interacting nodes vs a 'stay still' baseline."""
    net.eval()
    losses, err, still, moved, chained = [], [], [], [], []
    moved_1cm = pairs.moved_nodes(0.01)
    for i in range(0, len(pairs), batch):
        idx = torch.arange(i, min(i + batch, len(pairs)))
        graph, A, tl, tc, w = pairs.batch(idx)
        loss, _ = one_step_loss(net, graph, A, tl, tc, w)
        losses.append(float(loss) * len(idx))
        _, c, _ = net(graph, adjacency=A, quasi_static=False)
        hit = (A.any(2) & (w > 0))
        mv = moved_1cm[idx] & hit
        err.append(((c - tc).norm(dim=-1) * 100)[hit])
        still.append(((graph.centers - tc).norm(dim=-1) * 100)[hit])
        moved.append(mv[hit])
        chained.append((mv.sum(1, keepdim=True) >= 2).expand_as(mv)[hit])   # in a step that moved two or more
    net.train()
    e, s, mv, ch = torch.cat(err), torch.cat(still), torch.cat(moved), torch.cat(chained)

    def mean(x):
        return float(x.mean()) if len(x) else float('nan')

    return {'loss': sum(losses) / len(pairs),
            'interacting_center_error_cm': mean(e), 'interacting_center_error_still_baseline_cm': mean(s),
            'interacting_nodes': len(e),
            # nodes whose encoded center moved > 1 cm: the pushes the GNN must predict
            'moved_center_error_cm': mean(e[mv]), 'moved_center_error_still_baseline_cm': mean(s[mv]),
            'moved_nodes': int(mv.sum()),
            # the same nodes in steps where two or more objects moved > 1 cm (box pushes box: chains)
            'chain_center_error_cm': mean(e[mv & ch]), 'chain_center_error_still_baseline_cm': mean(s[mv & ch]),
            'chain_nodes': int((mv & ch).sum())}


@torch.no_grad()
def update_average(averaged: PropagationNetwork, net: PropagationNetwork, decay: float) -> None:
    """One step of the weights' exponential moving average: averaged <- decay * averaged + (1 - decay) * net.

    Buffers (the latent normalisation) are copied: they are not trained.
    """
    for a, p in zip(averaged.parameters(), net.parameters(), strict=True):
        a.lerp_(p, 1.0 - decay)
    for a, b in zip(averaged.buffers(), net.buffers(), strict=True):
        a.copy_(b)


def _draw_batch(batch: int, pushed: Tensor, calm: Tensor, push_share: float,
                special: tuple[tuple[Tensor, float], ...] = ()) -> Tensor:
    """(batch,) pair indices: ``push_share`` of them drawn from ``pushed``, the rest from ``calm``. Each
    ``(pool, share)`` of ``special`` (pools inside ``pushed``: chains, long pushes) takes its share of the
    pushed part first, in order; a share whose pool is empty goes to the plain pushes, the calm share to the
    pushes when no pair is calm."""
    def draw(pool: Tensor, n: int) -> Tensor:
        return pool[torch.randint(len(pool), (n,))] if n and len(pool) else pool[:0]

    counts, left = [], batch
    for pool, share in special:
        n = min(round(batch * share), left) if len(pool) else 0
        counts.append(n)
        left -= n
    n_push = max(round(batch * push_share) - (batch - left), 0) if len(pushed) else 0
    n_calm = left - n_push
    if not len(calm):   # every pair moved something: the calm share is drawn from the pushes
        n_push, n_calm = n_push + n_calm, 0
    drawn = [draw(pool, n) for (pool, _), n in zip(special, counts, strict=True)]
    return torch.cat([*drawn, draw(pushed, n_push), draw(calm, n_calm)])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='train_dynamics', description=__doc__.split('\n\n')[0])
    p.add_argument('--data', nargs='+', required=True, help='training bags or folders of bags')
    p.add_argument('--out', required=True, help='run folder (dynamics.pt, metrics.json, loss.png)')
    p.add_argument('--cache', help='latent cache folder (default: <out>/../latents/<data folder name>)')
    p.add_argument('--autoencoder', help='autoencoder checkpoint (default: the shipped one)')
    p.add_argument('--variant', choices=sorted(VARIANTS), default='full',
                   help="'full' (adjacency from the NeRF densities) or 'dense' (ablation)")
    p.add_argument('--steps', type=int, default=4000)
    p.add_argument('--minutes', type=float, default=0.0, help='stop after this wall time (0 = no limit)')
    p.add_argument('--batch', type=int, default=128)
    p.add_argument('--lr', type=float, default=None, help='learning rate (default: the config)')
    p.add_argument('--push-share', type=float, default=0.5,
                   help='fraction of each batch drawn from pairs where an object moved (pushes are rare)')
    p.add_argument('--push-threshold', type=float, default=0.005, help='xy motion (m) that counts as a push')
    p.add_argument('--chain-share', type=float, default=0.0,
                   help='fraction of each batch drawn from pairs where two or more objects moved (one box '
                        'pushing another; part of --push-share, 0 = no such draw)')
    p.add_argument('--long-push-share', type=float, default=0.0,
                   help='fraction of each batch drawn from start pairs whose next --rollout-steps steps carry a '
                        'box farther than --long-push-distance (sustained pushes; part of --push-share, 0 = off)')
    p.add_argument('--long-push-distance', type=float, default=0.1,
                   help='xy travel (m) within the rollout that makes a start a long push')
    p.add_argument('--center-weight', type=float, default=None, help='center loss weight (default: the config)')
    p.add_argument('--train-dilation', type=int, default=None,
                   help='box-kernel radius (voxels) the occupancy grids grow by before A is read from them, in '
                        'training (default: the config, or --init\'s; 0 = A as the search sees it undilated)')
    p.add_argument('--rollout-steps', type=int, default=1,
                   help='train on the mean loss of rollouts this long (1 = the one-step loss of the paper)')
    p.add_argument('--rollout-adjacency', choices=('observed', 'drifted'), default='observed',
                   help="A within training rollouts: 'observed' (the recorded contacts) or 'drifted' (the "
                        'recorded grids moved to where the rollout put each object, as inference sees them); '
                        'validation rollouts always use the observed A')
    p.add_argument('--rollout-quasi-static', action='store_true',
                   help='training rollouts hold the nodes without an incoming edge, as inference does '
                        '(default: every node is updated, as in the one-step stage)')
    p.add_argument('--drift-voxels', type=int, default=3,
                   help="'drifted': the largest relative drift (voxels per axis) told apart")
    p.add_argument('--rest-threshold', type=float, default=0.0,
                   help='training targets: a box whose encoded center moves less than this (m) in xy is held at '
                        'its encoding at t (0 = off: the encodings at t+1)')
    p.add_argument('--ema', type=float, default=0.0,
                   help='write (and validate) an exponential moving average of the weights with this decay per '
                        'step, e.g. 0.99 (0 = off: the last step\'s weights); the last step\'s weights then go to '
                        'dynamics_last.pt, validated at the end')
    p.add_argument('--init', help='start from this dynamics checkpoint (fine-tuning; keeps its normalisation)')
    p.add_argument('--val-rollout-steps', type=int, default=8,
                   help='also validate the center error after rollouts this long (0 = off)')
    p.add_argument('--val-fraction', type=float, default=0.05,
                   help='share of the --data bags held out for validation (drawn with --seed)')
    p.add_argument('--val-data', nargs='+',
                   help='validate on these bags (or folders) instead of a share of --data; bags also named in '
                        '--data are not trained on (the same validation set when the training set grows)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--threads', type=int, default=0)
    p.add_argument('--cache-only', action='store_true',
                   help='encode the bags into the latent cache (and their occupancy), then stop: run several at once '
                        'on parts of the bags to use every core, then train on all of them')
    p.add_argument('--quiet', action='store_true')
    return p


def _plot(history: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    rollouts = [h for h in history if 'rollout' in h['val']]
    fig, ax = plt.subplots(1, 3 if rollouts else 2, figsize=(13.5 if rollouts else 9, 3.2))
    steps = [h['step'] for h in history]
    trained = [h for h in history if h['train_loss'] is not None]
    ax[0].semilogy([h['step'] for h in trained], [h['train_loss'] for h in trained], label='train')
    ax[0].semilogy(steps, [h['val']['loss'] for h in history], label='validation (one step)')
    ax[0].set_xlabel('step')
    ax[0].set_title('training loss')
    ax[0].legend()
    ax[1].plot(steps, [h['val']['interacting_center_error_cm'] for h in history], label='GNN')
    ax[1].plot(steps, [h['val']['interacting_center_error_still_baseline_cm'] for h in history], '--',
               label='stay still')
    ax[1].set_xlabel('step')
    ax[1].set_title('one-step center error, contacts (cm)')
    ax[1].legend()
    if rollouts:
        r = [h['val']['rollout'] for h in rollouts]
        ax[2].plot([h['step'] for h in rollouts], [x['moved_center_error_cm'] for x in r], label='GNN')
        ax[2].plot([h['step'] for h in rollouts], [x['moved_center_error_still_baseline_cm'] for x in r], '--',
                   label='stay still')
        ax[2].set_xlabel('step')
        ax[2].set_title(f'center error after {r[0]["steps"]} steps, moved boxes (cm)')
        ax[2].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@stops_cleanly('train_dynamics')
def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.rollout_steps < 1:
        parser.error('--rollout-steps must be >= 1')
    if args.val_rollout_steps < 0:
        parser.error('--val-rollout-steps must be >= 0')
    if args.rest_threshold < 0:
        parser.error('--rest-threshold must be >= 0')
    if not 0 <= args.push_share <= 1:
        parser.error('--push-share must be in [0, 1]')
    if not 0 <= args.chain_share <= args.push_share:
        parser.error('--chain-share must be in [0, --push-share]')
    if not 0 <= args.long_push_share <= args.push_share - args.chain_share + 1e-9:
        parser.error('--long-push-share must be in [0, --push-share - --chain-share]')
    if args.long_push_distance <= 0:
        parser.error('--long-push-distance must be > 0')
    if args.drift_voxels < 1:
        parser.error('--drift-voxels must be >= 1')
    if not 0 <= args.ema < 1:
        parser.error('--ema must be in [0, 1)')
    if args.train_dilation is not None and args.train_dilation < 0:
        parser.error('--train-dilation must be >= 0')
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    init = None
    try:
        ckpt = Path(args.autoencoder) if args.autoencoder else default_checkpoint()
        ae, _ = load_checkpoint(ckpt, bf16=False)   # the latents in fp32, as the planner encodes
        bags = find_bags(args.data)
        val_bags = find_bags(args.val_data) if args.val_data else []
        if args.init:
            init, init_extra = load_dynamics(args.init)
            if init.cfg.adjacency != VARIANTS[args.variant].adjacency:
                raise CheckpointError(f'{args.init}: adjacency {init.cfg.adjacency!r} is not the {args.variant} '
                                      f'variant\'s {VARIANTS[args.variant].adjacency!r}')
            if init.cfg.latent_dim != ae.cfg.latent_dim:
                raise CheckpointError(f'{args.init}: latent_dim {init.cfg.latent_dim} != the autoencoder\'s '
                                      f'{ae.cfg.latent_dim}')
            mismatch = pairing_mismatch(ae, init_extra)
            if mismatch:
                print(f'train_dynamics: warning: --init {args.init} was {mismatch}', file=sys.stderr)
    except (CheckpointError, FileNotFoundError) as exc:
        print(f'train_dynamics: {exc}', file=sys.stderr)
        return 2
    cache = Path(args.cache) if args.cache else out.parent / 'latents' / Path(args.data[0]).name
    t0 = time.monotonic()
    # --val-data bags are encoded (and their occupancy decoded) with the rest; a bag named twice is cached once
    paths = list(dict.fromkeys(build_cache(ae, ckpt, [*bags, *val_bags], cache, progress=not args.quiet)))
    ae_digest = weights_digest(ae)   # recorded in every dynamics.pt written (the weights do not change)
    cfg = replace(init.cfg if init is not None else VARIANTS[args.variant], latent_dim=ae.cfg.latent_dim,
                  **({'learning_rate': args.lr} if args.lr else {}),
                  **({'center_loss_weight': args.center_weight} if args.center_weight is not None else {}),
                  **({'train_dilation': args.train_dilation} if args.train_dilation is not None else {}))
    wm = WorldModel(ae, kappa=cfg.occupancy_threshold)
    cache_occupancy(wm, paths, progress=not args.quiet)
    encode_seconds = time.monotonic() - t0
    if args.cache_only:
        print(f'train_dynamics: {len(paths)} bags in the cache {cache} ({encode_seconds:.0f} s)')
        return 0
    if val_bags:
        val_names = {bag.name for bag in val_bags}   # the cache keys bags by folder name
        val_paths = [p for p in paths if p.stem in val_names]
        train_paths = [p for p in paths if p.stem not in val_names]
    else:
        n_val = min(max(1, int(len(paths) * args.val_fraction)), len(paths) - 1)
        order = rng.permutation(len(paths))
        val_paths = [paths[i] for i in sorted(order[:n_val])]
        train_paths = [paths[i] for i in sorted(order[n_val:])]
    if not train_paths:
        print('train_dynamics: every --data bag is a --val-data bag: nothing to train on', file=sys.stderr)
        return 2
    follow_drift = args.rollout_adjacency == 'drifted' and args.rollout_steps > 1
    rollout_quasi_static = args.rollout_quasi_static and args.rollout_steps > 1
    voxel_x, voxel_y = (float(v) for v in ae.encoder.voxel_size[:2])
    train = build_pairs(train_paths, ae.cfg.grid, cfg.train_dilation, cfg.occupancy_threshold,
                        args.rest_threshold, args.drift_voxels if follow_drift else 0, (voxel_x, voxel_y))
    if not val_paths:
        print('train_dynamics: a single bag: validating on the training pairs', file=sys.stderr)
    val = build_pairs(val_paths, ae.cfg.grid, cfg.train_dilation, cfg.occupancy_threshold) if val_paths else train
    net = PropagationNetwork(cfg)
    if init is not None:
        net.load_state_dict(init.state_dict())
    else:
        visible = train.weight.flatten() > 0
        net.set_normalisation(train.target_latents.flatten(0, 1)[visible])
    opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=args.steps, eta_min=cfg.learning_rate * 0.05)
    moved_count = train.moved_count(args.push_threshold)
    inter = (moved_count > 0).nonzero()[:, 0]
    chains = (moved_count >= 2).nonzero()[:, 0]
    calm = (moved_count == 0).nonzero()[:, 0]
    long_pushes = (train.travel(args.rollout_steps) > args.long_push_distance).nonzero()[:, 0]
    print(f'train_dynamics: {len(train)} training pairs ({int(train.interacting.sum())} with contacts, '
          f'{len(inter)} with a push, {len(chains)} moving two or more, {len(long_pushes)} starting a push '
          f'longer than {args.long_push_distance * 100:g} cm), {len(val)} validation, '
          f'variant {args.variant}, {args.rollout_steps}-step loss, cache {cache}')

    # --ema: the averaged copy is what is validated and written; the optimiser steps ``net``
    averaged = copy.deepcopy(net) if args.ema else net

    def validation(model: PropagationNetwork | None = None) -> dict:
        model = averaged if model is None else model
        v = validate(model, val)
        if args.val_rollout_steps:
            v['rollout'] = validate_rollout(model, val, args.val_rollout_steps, args.push_threshold)
        return v

    def write(step: int) -> None:
        extra = {'autoencoder_weights_sha256': ae_digest, 'steps': step, 'seed': args.seed,
                 'train_pairs': len(train), 'train_bags': len(train_paths), 'rollout_steps': args.rollout_steps,
                 'rest_threshold': args.rest_threshold, 'init': args.init,
                 'rollout_adjacency': args.rollout_adjacency if follow_drift else 'observed',
                 'rollout_quasi_static': rollout_quasi_static}
        save_dynamics(out / 'dynamics.pt', averaged, {**extra, 'ema_decay': args.ema})
        if args.ema:
            save_dynamics(out / 'dynamics_last.pt', net, {**extra, 'ema_decay': 0.0})
        metrics = {'variant': args.variant, 'config': cfg.to_dict(), 'args': vars(args), 'autoencoder': str(ckpt),
                   'encode_and_occupancy_seconds': encode_seconds, 'train_seconds': time.monotonic() - t_train,
                   'train_pairs': len(train), 'train_pairs_with_contacts': int(train.interacting.sum()),
                   'train_pairs_with_push': len(inter), 'train_pairs_moving_two_or_more': len(chains),
                   'train_pairs_starting_long_push': len(long_pushes),
                   'val_pairs': len(val),
                   'val_bags': [p.name.removesuffix('.npz') for p in val_paths],
                   'machine': {'cpu_count': os.cpu_count(), 'torch_threads': torch.get_num_threads()},
                   'history': history, 'final': history[-1] if history else None, 'last_weights_val': last_val}
        write_text_atomic(out / 'metrics.json', json.dumps(metrics, indent=2))

    history: list[dict] = []
    last_val: dict | None = None    # --ema: the last step's weights, validated once at the end
    if init is not None:
        history.append({'step': 0, 'train_loss': None, 'seconds': 0.0, 'val': validation()})
    t_train = time.monotonic()
    bar = tqdm(range(1, args.steps + 1), desc=f'train {args.variant}', disable=args.quiet)
    running, step, done = None, 0, 0
    try:
        for step in bar:
            idx = _draw_batch(args.batch, inter, calm, args.push_share,
                              ((chains, args.chain_share), (long_pushes, args.long_push_share)))
            loss, parts = rollout_loss(net, train, idx, args.rollout_steps, follow_drift, rollout_quasi_static)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            if args.ema:
                update_average(averaged, net, args.ema)
            done = step
            running = float(loss.detach()) if running is None else 0.98 * running + 0.02 * float(loss.detach())
            bar.set_postfix(loss=f'{running:.4f}', center=f'{parts["center_mse_cm2"]:.3f}')
            last = step == args.steps or (args.minutes and time.monotonic() - t_train > args.minutes * 60)
            if step % 200 == 0 or last:
                history.append({'step': step, 'train_loss': running, 'seconds': time.monotonic() - t_train,
                                'val': validation()})
                if last and args.ema:
                    last_val = validation(net)
                write(step)   # a checkpoint at every validation: an interrupted run keeps its progress
            if last:
                break
    except KeyboardInterrupt:
        bar.close()
        write(done)   # the weights after the last finished step (validated last at the step history ends with)
        print(f'train_dynamics: stopped at step {done}; {out / "dynamics.pt"} holds its weights '
              f'(--init it to go on)', file=sys.stderr, flush=True)
        raise
    if step == 0:    # no training step ran (--steps 0): the loop wrote nothing
        write(step)
    if history:
        _plot(history, out / 'loss.png')
        v = history[-1]['val']
        print(f'train_dynamics: step {step}, validation loss {v["loss"]:.4f}, contact center error '
              f'{v["interacting_center_error_cm"]:.3f} cm '
              f'(stay still {v["interacting_center_error_still_baseline_cm"]:.3f})')
    print(f'train_dynamics: wrote {out / "dynamics.pt"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
