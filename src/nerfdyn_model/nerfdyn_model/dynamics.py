"""GNN latent dynamics (paper Sec. 4, Appendix C, Algorithm 1): a propagation network over objects.

Each node is one object: its latent z_i and its center c_i (the NeRF's origin in the object-relative
config; the hull-box center otherwise). The edge encoder F_e(z_i, z_j, c_i - c_j) and the node
propagator F_z(z_i^t, Σ_j A_ij e_ij) (3 × 256 hidden each) run L message-passing steps. F_z predicts
the change of (z_i, c_i) — residual, so an untouched object starts out still. Positions enter only as
differences: the table is the same everywhere, so pushing physics is translation invariant.

Adjacency (``adjacency``):
- ``'estimated'`` (the paper's full model): at inference A is recomputed from the occupancy grids of
  the current node states at every message-passing step (Algorithm 1, line 7);
- ``'once'`` (ablation): A once per time step, from occupancy grids dilated by a box kernel;
- ``'dense'`` (ablation): every object influences every other one.
Training always uses A constant within a step, from dilated occupancy grids (Appendix C).
The controlled node (the pusher) is set to T(q_t)[z_a] and held fixed. ``quasi_static`` (line 12):
a node with no incoming edge keeps its latent bit for bit — we apply it inside the message passing
too, so an isolated node never changes and its cached occupancy stays valid.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields

import torch
from torch import Tensor, nn

from nerfdyn_model.encoder import mlp

ADJACENCY_MODES = ('estimated', 'once', 'dense')


@dataclass(frozen=True)
class DynamicsConfig:
    """GNN sizes and the ablation switches (centers in meters, grids in voxels).

    ``motion_features`` (a departure from the paper, measured): F_e also gets each endpoint's
    displacement within the current step — for the controlled node the action itself. The pusher's
    position at t+1 relative to an object at t does not say whether it pushed the object or just
    arrived next to it; its motion does. On the training pairs a small MLP on relative positions
    predicts the pushed boxes' motion with 1.44 cm error (staying still: 1.80 cm), with the pusher's
    motion added 0.94 cm.

    ``pushed_only`` (a departure, with ``quasi_static``): a node is updated only once it has an incoming
    edge from the pusher or from a node already updated in this step — a chain of contacts from the pusher.
    The paper updates every node with any incoming edge, so two boxes resting against each other, far from
    the pusher, are updated at every step, and the GNN's error on that contact (millimeters per step) makes
    them creep in every prediction; under quasi-static pushing nothing moves that the pusher does not reach.

    ``still_distance`` (a departure, inference only): at each message-passing step, a node whose update would
    move its center less than this in the plane keeps its state from before the step. With dilated grids a box
    next to the pusher gets an edge before it is touched, and the GNN answers with a sub-millimeter update;
    holding it avoids that creep, and the box needs no new occupancy decode, which is most of the search's cost.

    ``occupancy_threshold``: the shipped cpu autoencoder's density is soft, so κ = 2 (its default)
    gives grids 3x the true box volume whose neighbours nearly always overlap; at κ = 20 the grids
    hold about the boxes' true volume (71 voxels against ~77) with the same center-of-mass error.
    """

    name: str = 'full'
    latent_dim: int = 64
    hidden: tuple[int, ...] = (256, 256, 256)       # F_e and F_z hidden layers (paper)
    edge_dim: int = 256                             # n_e
    message_steps: int = 3                          # L
    adjacency: str = 'estimated'
    quasi_static: bool = True
    pushed_only: bool = False                       # quasi-static: move only nodes a chain of edges links to
                                                    # the pusher (see below); False: any incoming edge (paper)
    occupancy_threshold: float = 20.0               # κ for occupancy grids and centers of mass (see below)
    train_dilation: int = 1                         # box-kernel radius (voxels) for training and 'once'
    inference_dilation: int = 0                     # for 'estimated' at inference (paper: none)
    dilate_pusher_only: bool = False                # inference_dilation for the pusher's contacts only (ours):
                                                    # boxes resting side by side stay apart in A as undilated
    dilate_moved_only: bool = False                 # inference_dilation for the contacts of boxes this step
                                                    # has moved so far only (ours): chains of pushed boxes
    still_distance: float = 0.0                     # m, inference (ours): a node the GNN moves less than this in
                                                    # the plane stays as it was (see below); 0 = off (paper)
    center_scale: float = 0.01                      # centers enter the GNN in cm
    motion_features: bool = True                    # edges also see how far both nodes moved this step
    center_loss_weight: float = 1.0
    learning_rate: float = 1e-3

    def __post_init__(self) -> None:
        if self.adjacency not in ADJACENCY_MODES:
            raise ValueError(f'adjacency must be one of {ADJACENCY_MODES}, got {self.adjacency!r}')
        if self.message_steps < 1:
            raise ValueError(f'message_steps must be >= 1, got {self.message_steps}')
        if self.train_dilation < 0 or self.inference_dilation < 0:
            raise ValueError('dilations must be >= 0')
        if self.dilate_pusher_only and self.dilate_moved_only:
            raise ValueError('dilate_pusher_only and dilate_moved_only exclude each other')
        if not (math.isfinite(self.still_distance) and self.still_distance >= 0):
            raise ValueError(f'still_distance must be a finite distance >= 0 m, got {self.still_distance}')

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> DynamicsConfig:
        known = {f.name for f in fields(DynamicsConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f'unknown dynamics config fields {unknown}')
        return DynamicsConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def dilate_occupancy(occupancy: Tensor, radius: int) -> Tensor:
    """(..., D, H, W) bool grids grown by a (2r+1)^3 box kernel of ones, clipped to the grid.

    The cube is the product of three intervals, so the grids grow along one axis at a time by ORs of shifted
    slices: the same grids as a 3-D max pool, 25-30x faster on CPU (the search dilates at every message-passing
    step)."""
    out = occupancy
    if radius <= 0:
        return out
    for dim in (-3, -2, -1):
        n = out.shape[dim]
        grown = out.clone()
        for shift in range(1, min(radius, n - 1) + 1):
            grown.narrow(dim, shift, n - shift).logical_or_(out.narrow(dim, 0, n - shift))
            grown.narrow(dim, 0, n - shift).logical_or_(out.narrow(dim, shift, n - shift))
        out = grown
    return out


def adjacency_from_occupancy(occupancy: Tensor, radius: int = 0, dilated: Tensor | None = None) -> Tensor:
    """A_ij = 1 if the (dilated) occupancy grids of objects i and j share a voxel, i ≠ j.

    Args:
        occupancy: (B, m, D, H, W) bool.
        radius: the box-kernel radius (voxels) the grids grow by.
        dilated: (B, m) bool; if given, only the pairs with at least one of these nodes read the grown grids,
            the other pairs the grids as they are.
    Returns:
        (B, m, m) bool, zero diagonal.
    """
    def overlap(grids: Tensor) -> Tensor:
        flat = grids.flatten(2).float()                                          # (B, m, N)
        return torch.bmm(flat, flat.transpose(1, 2)) > 0

    grown = overlap(dilate_occupancy(occupancy, radius))
    if dilated is not None and radius > 0:
        pairs = dilated.unsqueeze(2) | dilated.unsqueeze(1)
        grown = (grown & pairs) | overlap(occupancy)
    eye = torch.eye(occupancy.shape[1], dtype=torch.bool, device=occupancy.device)
    return grown & ~eye


def shift_grid_xy(occupancy: Tensor, dy: int, dx: int) -> Tensor:
    """(..., D, H, W) grids moved by (dy, dx) voxels along H (y) and W (x), zero-filled at the edges."""
    H, W = occupancy.shape[-2:]
    out = torch.zeros_like(occupancy)
    ys, yd = (slice(0, H - dy), slice(dy, H)) if dy >= 0 else (slice(-dy, H), slice(0, H + dy))
    xs, xd = (slice(0, W - dx), slice(dx, W)) if dx >= 0 else (slice(-dx, W), slice(0, W + dx))
    out[..., yd, xd] = occupancy[..., ys, xs]
    return out


def drift_adjacency_table(occupancy: Tensor, radius: int, max_shift: int) -> Tensor:
    """A for every relative xy displacement of two objects' grids up to ``max_shift`` voxels.

    ``table[b, i, j, dy + S, dx + S]`` is A_ij after object i has moved (dy, dx) voxels relative to j
    (``table[..., S, S]`` is :func:`adjacency_from_occupancy`). A rollout uses it to ask whether two
    objects touch where the model has put them, without decoding the model's latents again.

    Args:
        occupancy: (B, m, D, H, W) bool.
    Returns:
        (B, m, m, 2S+1, 2S+1) bool, zero diagonal.
    """
    occ = dilate_occupancy(occupancy, radius)
    flat = occ.flatten(2).float()                                                   # (B, m, N)
    S = max_shift
    table = torch.zeros(*occ.shape[:2], occ.shape[1], 2 * S + 1, 2 * S + 1, dtype=torch.bool)
    eye = torch.eye(occ.shape[1], dtype=torch.bool, device=occ.device)
    for dy in range(-S, S + 1):
        for dx in range(-S, S + 1):
            moved = shift_grid_xy(occ, dy, dx).flatten(2).float()
            table[..., dy + S, dx + S] = (torch.bmm(moved, flat.transpose(1, 2)) > 0) & ~eye
    return table


def adjacency_after_drift(table: Tensor, offsets: Tensor) -> Tensor:
    """A where each object has drifted ``offsets`` voxels from where the table's grids were observed.

    Args:
        table: (B, m, m, 2S+1, 2S+1) from :func:`drift_adjacency_table`.
        offsets: (B, m, 2) long, each object's drift as (dy, dx) voxels; relative drifts beyond S are
            clipped to S (a drift that large has either parted the two or pressed them together).
    Returns:
        (B, m, m) bool.
    """
    S = (table.shape[-1] - 1) // 2
    rel = (offsets.unsqueeze(2) - offsets.unsqueeze(1)).clamp(-S, S) + S             # (B, m, m, 2): i relative to j
    flat = table.flatten(-2)                                                        # (B, m, m, (2S+1)^2)
    index = (rel[..., 0] * (2 * S + 1) + rel[..., 1]).unsqueeze(-1)
    return flat.gather(-1, index).squeeze(-1)


@dataclass
class GraphState:
    """A batch of scenes as graphs.

    Attributes:
        latents: (B, m, k); centers: (B, m, 3) meters.
        controlled: (B,) long index of the controlled node (its entries are already T(q)[z_a]).
        node_mask: (B, m) bool, False for padding nodes.
        start_centers: (B, m, 3) the centers before the step (the controlled node before its action);
            None = ``centers``.
    """

    latents: Tensor
    centers: Tensor
    controlled: Tensor
    node_mask: Tensor
    start_centers: Tensor | None = None


# (latents (B, m, k), centers (B, m, 3), which (B, m) bool: nodes whose state changed) -> (B, m, m) adjacency
AdjacencyFn = Callable[[Tensor, Tensor, Tensor], Tensor]


class PropagationNetwork(nn.Module):
    """F_e, F_z and the latent normalisation (buffers set from the training data)."""

    def __init__(self, cfg: DynamicsConfig):
        super().__init__()
        self.cfg = cfg
        k = cfg.latent_dim
        self.edge = mlp([2 * k + (9 if cfg.motion_features else 3), *cfg.hidden, cfg.edge_dim])
        self.node = mlp([k + cfg.edge_dim, *cfg.hidden, k + 3])
        self.register_buffer('latent_mean', torch.zeros(k))
        self.register_buffer('latent_std', torch.ones(k))
        self.sparse_inference = True      # False: every pair's message and every node's update, as in training

    def set_normalisation(self, latents: Tensor) -> None:
        """latents (N, k) from the training set."""
        self.latent_mean.copy_(latents.mean(0))
        self.latent_std.copy_(latents.std(0).clamp(min=1e-3))

    def normalise(self, z: Tensor) -> Tensor:
        return (z - self.latent_mean) / self.latent_std

    def messages(self, zn: Tensor, centers: Tensor, start: Tensor) -> Tensor:
        """e_ij = F_e(z_i, z_j, c_i - c_j[, motion_i, motion_j]) for all pairs → (B, m, m, n_e).

        zn (B, m, k) normalised latents; centers (B, m, 3) now; start (B, m, 3) at the step's start."""
        B, m = zn.shape[:2]
        pair = (B, m, m, -1)
        motion = (centers - start) / self.cfg.center_scale
        return self.edge_messages(zn.unsqueeze(2).expand(pair), zn.unsqueeze(1).expand(pair),
                                  centers.unsqueeze(2).expand(pair), centers.unsqueeze(1).expand(pair),
                                  motion.unsqueeze(2).expand(pair), motion.unsqueeze(1).expand(pair))

    def edge_messages(self, z_i: Tensor, z_j: Tensor, c_i: Tensor, c_j: Tensor, motion_i: Tensor,
                      motion_j: Tensor) -> Tensor:
        """F_e on matching rows (..., ·) of receivers i and senders j: normalised latents, centers (m), motions
        this step (cm; used with ``motion_features``) → (..., n_e). The one place the edge input is laid out."""
        parts = [z_i, z_j, (c_i - c_j) / self.cfg.center_scale]
        if self.cfg.motion_features:
            parts += [motion_i, motion_j]
        return self.edge(torch.cat(parts, dim=-1))

    def propagate(self, zn0: Tensor, edges: Tensor, adjacency: Tensor) -> tuple[Tensor, Tensor]:
        """F_z(z_i^t, Σ_j A_ij e_ij) → (Δz normalised (B, m, k), Δc in meters (B, m, 3))."""
        incoming = (adjacency.unsqueeze(-1).to(edges.dtype) * edges).sum(2)
        out = self.node(torch.cat([zn0, incoming], dim=-1))
        return out[..., :-3], out[..., -3:] * self.cfg.center_scale

    def propagate_sparse(self, zn0: Tensor, zn: Tensor, centers: Tensor, start: Tensor, adjacency: Tensor,
                         update: Tensor) -> tuple[Tensor, Tensor]:
        """``propagate(zn0, messages(zn, centers, start), adjacency)`` at the nodes ``update`` (B, m) only, from
        the edges A_ij = 1 into them only (zeros elsewhere): what inference needs, where a few of the B m² pairs
        carry an edge. Returns (Δz normalised (B, m, k), Δc (B, m, 3))."""
        B, m, k = zn.shape
        s = self.cfg.center_scale
        b, i, j = (adjacency & update.unsqueeze(2)).nonzero(as_tuple=True)
        motion = (centers - start) / s
        edges = self.edge_messages(zn[b, i], zn[b, j], centers[b, i], centers[b, j], motion[b, i], motion[b, j])
        incoming = edges.new_zeros(B, m, edges.shape[-1]).index_put_((b, i), edges, accumulate=True)
        ub, ui = update.nonzero(as_tuple=True)
        out = self.node(torch.cat([zn0[ub, ui], incoming[ub, ui]], dim=-1))
        dz = zn.new_zeros(B, m, k).index_put_((ub, ui), out[:, :-3].to(zn.dtype))
        dc = centers.new_zeros(B, m, 3).index_put_((ub, ui), (out[:, -3:] * s).to(centers.dtype))
        return dz, dc

    def forward(self, graph: GraphState, adjacency: Tensor | None = None, adjacency_fn: AdjacencyFn | None = None,
                quasi_static: bool | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """One time step (Algorithm 1, lines 4-12).

        Args:
            graph: the nodes at t, the controlled one already transformed.
            adjacency: (B, m, m) bool, constant within the step (training, 'once'); or
            adjacency_fn: recomputes A from the current node states at each message-passing step
                ('estimated' at inference). Ignored for ``adjacency='dense'``.
            quasi_static: overrides the config (training updates every node, so that the model also
                learns that an object without contacts stays put — the 'no quasi-static' ablation).
        Returns:
            latents (B, m, k), centers (B, m, 3) at t+1, and ``touched`` (B, m) bool: nodes with an
            incoming edge (``pushed_only``: from a moving node) at some message-passing step (the others
            are unchanged when quasi-static).
        """
        cfg = self.cfg
        quasi_static = cfg.quasi_static if quasi_static is None else quasi_static
        B, m, _ = graph.latents.shape
        idx = torch.arange(m, device=graph.latents.device)
        free = graph.node_mask & (idx.unsqueeze(0) != graph.controlled.unsqueeze(1))   # nodes the GNN updates
        valid_pair = graph.node_mask.unsqueeze(1) & graph.node_mask.unsqueeze(2)
        zn0 = self.normalise(graph.latents)
        z, c = graph.latents, graph.centers
        start = graph.centers if graph.start_centers is None else graph.start_centers
        zn = zn0
        touched = torch.zeros_like(free)
        changed = torch.zeros_like(free)
        changed[torch.arange(B), graph.controlled] = True                               # the pusher moved
        for _ in range(cfg.message_steps):
            if cfg.adjacency == 'dense':
                A = valid_pair & ~torch.eye(m, dtype=torch.bool, device=z.device)
            elif adjacency is not None:
                A = adjacency & valid_pair
            elif adjacency_fn is not None:
                A = adjacency_fn(z, c, changed) & valid_pair
            else:
                raise ValueError("adjacency or adjacency_fn is needed unless adjacency='dense'")
            A = A & free.unsqueeze(2)                                                   # controlled node fixed
            # an edge starts a node moving if any (pushed_only: one from the pusher or a node it moved)
            has_edge = (A & changed.unsqueeze(1)).any(dim=2) if cfg.pushed_only else A.any(dim=2)
            touched = touched | has_edge
            update = free & (touched if quasi_static else torch.ones_like(free))
            if not update.any():
                break
            if torch.is_grad_enabled() or not self.sparse_inference:
                dz, dc = self.propagate(zn0, self.messages(zn, c, start), A)
            else:       # inference: only the nodes updated, from their edges (same values)
                dz, dc = self.propagate_sparse(zn0, zn, c, start, A, update)
            if cfg.still_distance > 0 and not torch.is_grad_enabled():
                update = update & (dc[..., :2].norm(dim=-1) >= cfg.still_distance)
            upd = update.unsqueeze(-1)
            z = torch.where(upd, graph.latents + dz * self.latent_std, graph.latents)
            c = torch.where(upd, graph.centers + dc, graph.centers)
            # the controlled node stays T(q)[z_a]: it is never in `update`
            zn = self.normalise(z)
            changed = changed | update
        return z, c, touched


def prediction_loss(net: PropagationNetwork, latents: Tensor, centers: Tensor, target_latents: Tensor,
                    target_centers: Tensor, weight: Tensor) -> tuple[Tensor, dict]:
    """MSE (Appendix C) on normalised latents + weighted centers (in cm), averaged over weighted nodes.

    Args:
        latents/centers: (B, m, k)/(B, m, 3) predicted; target_*: the encodings at t+1;
        weight: (B, m) float, 1 for nodes that count (0: padding, the controlled node, nodes not
            visible in either frame).
    """
    zl = ((net.normalise(latents) - net.normalise(target_latents)) ** 2).mean(-1)
    cl = (((centers - target_centers) / net.cfg.center_scale) ** 2).mean(-1)
    denom = weight.sum().clamp(min=1)
    latent_loss = (zl * weight).sum() / denom
    center_loss = (cl * weight).sum() / denom
    loss = latent_loss + net.cfg.center_loss_weight * center_loss
    return loss, {'latent_mse': float(latent_loss.detach()), 'center_mse_cm2': float(center_loss.detach())}


def one_step_loss(net: PropagationNetwork, graph: GraphState, adjacency: Tensor, target_latents: Tensor,
                  target_centers: Tensor, weight: Tensor) -> tuple[Tensor, dict]:
    """One-step loss: :func:`prediction_loss` of one forward pass with A constant within the step.

    Args:
        adjacency: (B, m, m) bool from the dilated occupancy grids (constant within the step).
    """
    z, c, _ = net(graph, adjacency=adjacency, quasi_static=False)
    return prediction_loss(net, z, c, target_latents, target_centers, weight)


def carry_prediction(graph: GraphState, latents: Tensor, centers: Tensor) -> GraphState:
    """The next step's graph with its free nodes replaced by this step's predictions (a rollout).

    ``graph`` is the next step as observed (the controlled node already at t+1); every other node's
    latent, center and start center become the predicted ones, so errors compound as at inference."""
    free = graph.node_mask.clone()
    free[torch.arange(len(free), device=free.device), graph.controlled] = False
    f = free.unsqueeze(-1)
    start = graph.centers if graph.start_centers is None else graph.start_centers
    return GraphState(torch.where(f, latents, graph.latents), torch.where(f, centers, graph.centers),
                      graph.controlled, graph.node_mask, torch.where(f, centers, start))
