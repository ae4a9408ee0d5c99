"""The model API the planner and model_node use: encode → step → centers / occupancy / render.

A :class:`SceneState` is the model's belief about the scene: per object its latent, center and
hull box, plus what is derived from them and cached — the occupancy grid [σ(X_h, z_j) > κ] and the
center of mass x_com(z_j). The pusher is the controlled object: an action is a planar translation
of it. T(q)[z_a] is computed by warping the pusher's Φ-input volume stored at encoding time (one
grid_sample + Φ instead of re-projecting the images) and memoised per pusher offset (quantised to
``offset_quantum``), so a tree that revisits an offset pays nothing; states placed with the same
pusher template (``place_pusher``) share that memo. Objects whose latent did not change keep their
occupancy and center; only nodes the GNN touched are decoded again, and those through a second memo
keyed by their exact latent, center and box: children of one parent share the states of every object
the pusher does not reach (a cluster of boxes resting against each other moves the same in each), so
about a third of a search's decodes are repeats.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from nerfdyn_model.autoencoder import CompositionalAutoencoder
from nerfdyn_model.checkpoint import (
    default_checkpoint,
    default_dynamics_checkpoint,
    load_checkpoint,
    load_dynamics,
    pairing_mismatch,
)
from nerfdyn_model.dynamics import GraphState, PropagationNetwork, adjacency_from_occupancy
from nerfdyn_model.encoder import ObjectState, bf16_autocast


def torch_device(name: str, num_threads: int = 0) -> str:
    """The torch device a node's ``device`` parameter names ('cpu', 'cuda', 'cuda:N'); ``ValueError`` else.

    ``num_threads`` > 0 sets torch's CPU threads first (0: torch's default).
    """
    if num_threads:
        torch.set_num_threads(num_threads)
    try:
        dev = torch.device(name)
    except RuntimeError as exc:
        raise ValueError(f'{name!r} is not a torch device ({exc})') from None
    if dev.type == 'cuda' and not torch.cuda.is_available():
        raise ValueError(f'{name!r} but torch sees no CUDA device')
    if dev.type not in ('cpu', 'cuda'):
        raise ValueError(f"expected 'cpu', 'cuda' or 'cuda:N', got {name!r}")
    return str(dev)


BF16_SETTINGS = ('off', 'on', 'auto')


def native_bf16(device: str = 'cpu', cpuinfo: str = '/proc/cpuinfo') -> bool:
    """Whether ``device`` computes bf16 natively: a CUDA GPU that supports it, or a CPU with AVX512-BF16 or
    AMX (elsewhere torch emulates bf16 on CPU, ~4x slower than fp32)."""
    dev = torch.device(device)
    if dev.type == 'cuda':
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return False
    flags = next((line.split(':', 1)[1].split() for line in text.splitlines() if line.startswith('flags')), [])
    return 'avx512_bf16' in flags or 'amx_bf16' in flags


def resolve_bf16(setting: str, device: str = 'cpu') -> bool:
    """A ``bf16`` setting ('off', 'on', or 'auto': on where ``native_bf16``) → whether to plan in bf16."""
    if setting not in BF16_SETTINGS:
        raise ValueError(f"bf16 must be one of {', '.join(BF16_SETTINGS)}, got {setting!r}")
    return setting == 'on' or (setting == 'auto' and native_bf16(device))


@dataclass
class PusherModel:
    """The pusher as observed at encoding time, and the memo of its transformed latents.

    Attributes:
        volume: (1, C, D, H, W) Φ's input for the pusher; latent/center/box as encoded.
        memo: 'latent': latent-lattice offset (integers) → (k,) latent (bounded by the workspace's
            lattice; one entry with the object-centered Φ input); 'occupancy': (fine offset, lattice
            offset) → (D, H, W) grid, the oldest entries dropped beyond ``max_occupancy_memo`` (8 KB each
            on the cpu grid); 'density_volume': (1, 1, D', H', W') the volume decoder's density of that one
            latent; ('nodes', κ, bf16): the bytes of an object's (latent, center, box) → its (D, H, W) grid,
            for the objects of the states predicted from this observation, bounded the same way.
    """

    volume: Tensor
    latent: Tensor
    center: Tensor
    box: Tensor
    memo: dict = field(default_factory=dict)
    max_occupancy_memo: int = 8192


@dataclass
class SceneState:
    """The model's belief about one scene (m objects, the pusher among them).

    Attributes:
        latents: (m, k); centers: (m, 3) NeRF origins; boxes: (m, 2, 3); labels: (m,) object labels.
        pusher: index of the pusher among the m (-1: none); pusher_offset: (3,) meters moved since encoding.
        occupancy: (m, D, H, W) bool; com: (m, 3) centers of mass (the node center where the grid is empty).
        pusher_model: shared by every state predicted from the same observation.
    """

    latents: Tensor
    centers: Tensor
    boxes: Tensor
    labels: Tensor
    pusher: int
    pusher_offset: Tensor
    occupancy: Tensor
    com: Tensor
    pusher_model: PusherModel | None = None

    def objects(self) -> ObjectState:
        return ObjectState(self.latents, self.centers, self.boxes, self.labels)

    @property
    def pusher_position(self) -> Tensor:
        """(3,) the pusher's center of mass."""
        return self.com[self.pusher]


def _bounded_update(memo: dict, fresh: dict, limit: int) -> None:
    """Add ``fresh`` to ``memo`` and drop its oldest entries beyond ``limit``: a long session's memo stays bounded."""
    memo.update(fresh)
    for key in list(itertools.islice(memo, max(0, len(memo) - limit))):
        del memo[key]


class WorldModel:
    """Autoencoder + GNN behind one API. ``cache=False`` recomputes everything (for tests); ``node_memo=False``
    decodes every predicted object again, repeats too (the plain path the memo is checked against).

    ``refine_steps`` > 0: every encoding's object latents (the pusher's aside: its moves are Φ of its
    stored volume) get that many steps of test-time refinement against the observed views
    (:mod:`nerfdyn_model.refine`, Adam at ``refine_learning_rate``).
    """

    def __init__(self, autoencoder: CompositionalAutoencoder, dynamics: PropagationNetwork | None = None,
                 device: str = 'cpu', cache: bool = True, offset_quantum: float = 1e-3,
                 latent_quantum: float | None = None, kappa: float | None = None, bf16: bool = False,
                 refine_steps: int = 0, refine_learning_rate: float = 1e-2, node_memo: bool = True):
        if refine_steps < 0 or not refine_learning_rate > 0:
            raise ValueError(f'refine_steps must be >= 0 and refine_learning_rate > 0, got {refine_steps}, '
                             f'{refine_learning_rate}')
        self.refine_steps = int(refine_steps)
        self.refine_learning_rate = float(refine_learning_rate)
        self.ae = autoencoder.to(device).eval()
        self.dyn = dynamics.to(device).eval() if dynamics is not None else None
        self.device = device
        self.cache = cache
        self.node_memo = node_memo
        self.decoded_objects = 0        # objects' occupancy decoded so far (what the memos save shows here)
        self.quantum = offset_quantum
        # the paper's absolute NeRF input puts position into the latent: no coarse lattice there
        self.latent_quantum = latent_quantum or (0.01 if autoencoder.cfg.nerf_input == 'object_relative'
                                                 else offset_quantum)
        self.cfg = autoencoder.cfg
        self.bf16 = bf16
        self.pairing_warning: str | None = None   # set by load(): the dynamics trained on other weights
        self.grid_points = self.ae.encoder.grid_points.reshape(-1, 3)
        lattice = self.ae.encoder.grid_points                                   # (D, H, W, 3)
        self._axes = (lattice[0, 0, :, 0], lattice[0, :, 0, 1], lattice[:, 0, 0, 2])   # x (W,), y (H,), z (D,)
        # a volume decoder with hull culling reads each box's window of X_h only (same grid, ~10x fewer reads)
        self._windowed = self.cfg.decoder == 'volume' and self.cfg.hull_culling
        # κ: the dynamics model's (its adjacency was trained with it), else the autoencoder's
        self.kappa = kappa if kappa is not None else \
            dynamics.cfg.occupancy_threshold if dynamics is not None else self.cfg.density_threshold

    @staticmethod
    def load(autoencoder: str | Path | None = None, dynamics: str | Path | None = None, variant: str = 'full',
             device: str = 'cpu', refine_steps: int = 0, bf16: bool = False, **dynamics_overrides) -> WorldModel:
        """The shipped checkpoints by default; ``variant`` picks the shipped dynamics ('full' or 'dense');
        ``bf16``: the GNN and every occupancy decoding in bf16 (the encoder and refinement stay fp32).
        ``pairing_warning`` on the result says why the two files do not belong together (None when they do)."""
        ae, _ = load_checkpoint(autoencoder or default_checkpoint(), bf16=False)   # fp32 on any CPU
        dynamics_path = dynamics or default_dynamics_checkpoint(variant)
        net, extra = load_dynamics(dynamics_path, **dynamics_overrides)
        model = WorldModel(ae, net, device=device, refine_steps=refine_steps, bf16=bf16)
        mismatch = pairing_mismatch(ae, extra)
        model.pairing_warning = f'{dynamics_path} was {mismatch}' if mismatch else None
        return model

    # ----------------------------------------------------------------- encode
    @torch.no_grad()
    def encode(self, images: Tensor, labels: Tensor, projections: Tensor, object_labels: Tensor,
               pusher_label: int | None) -> SceneState:
        """Ω on one observation: images (V, 3, H, W) in [0, 1], labels (V, H, W), projections (V, 3, 4)."""
        dev = self.device
        objs = object_labels.to(dev)
        state, volumes = self.ae.encoder.encode_with_volumes(images.to(dev), labels.to(dev), projections.to(dev), objs)
        pusher = int((objs == pusher_label).nonzero()[0]) if pusher_label is not None and \
            bool((objs == pusher_label).any()) else -1
        if self.refine_steps:
            state = self._refined(state, images, labels, projections, pusher)
        pm = None
        if pusher >= 0:
            pm = PusherModel(volumes[pusher:pusher + 1], state.latents[pusher], state.centers[pusher],
                             state.boxes[pusher])
        occ = self.decode_occupancy(state.latents, state.centers, state.boxes)
        return SceneState(state.latents, state.centers, state.boxes, objs, pusher, torch.zeros(3, device=dev),
                          occ, self._com(occ, state.centers), pm)

    def encode_observation(self, obs, min_pixels: int = 3) -> SceneState:
        """Encode a perception :class:`MultiViewObservation` (any camera size: resized to the model's,
        K scaled with it). The objects are those with >= ``min_pixels`` label pixels in some view."""
        from nerfdyn_model.data import resize_views, seen_labels

        images, labels, projections = resize_views(obs.images, obs.labels, obs.projections, self.cfg.image_size)
        objects = seen_labels(labels, len(obs.object_names), min_pixels)
        if not objects:
            raise ValueError('no object is visible in the observation')
        return self.encode(torch.from_numpy(images).permute(0, 3, 1, 2).float().div(255.0),
                           torch.from_numpy(labels.astype(np.int64)), torch.from_numpy(projections),
                           torch.tensor(objects, dtype=torch.long), obs.pusher_label)

    def encode_frame(self, frame) -> SceneState:
        """Encode a :class:`nerfdyn_model.data.SceneFrame` (uint8 images, label images)."""
        from nerfdyn_perception.masks import load_object_table

        images = torch.from_numpy(frame.images).permute(0, 3, 1, 2).float().div(255.0)
        labels = torch.from_numpy(frame.labels.astype(np.int64))
        table = load_object_table()
        return self.encode(images, labels, torch.from_numpy(frame.projections),
                           torch.tensor(frame.object_labels, dtype=torch.long), table.pusher_label)

    def _refined(self, state: ObjectState, images: Tensor, labels: Tensor, projections: Tensor,
                 pusher: int) -> ObjectState:
        from nerfdyn_model.data import SceneFrame
        from nerfdyn_model.refine import refine_latents

        frame = SceneFrame(images=(images.permute(0, 2, 3, 1) * 255.0).round().to(torch.uint8).cpu().numpy(),
                           labels=labels.cpu().numpy().astype(np.uint8), projections=projections.cpu().numpy(),
                           object_labels=state.labels.tolist(), gt_centers=np.full((len(state.labels), 3), np.nan),
                           source='observation', num_objects=len(state.labels) - (pusher >= 0))
        free = torch.ones(len(state.labels), dtype=torch.bool)
        if pusher >= 0:
            free[pusher] = False
        return refine_latents(self.ae, frame, state, self.refine_steps, learning_rate=self.refine_learning_rate,
                              refine=free)

    # ----------------------------------------------------------------- decode
    @torch.no_grad()
    def decode_occupancy(self, latents: Tensor, centers: Tensor, boxes: Tensor,
                         volumes: Tensor | None = None) -> Tensor:
        """(n, D, H, W) bool [σ(X_h, z) > κ] for n objects (the NeRF runs only inside their boxes);
        ``volumes``: the latents' decoded density volumes (n, 1, D', H', W'), with a volume decoder."""
        if latents.shape[0] == 0:
            return torch.zeros(0, *self.cfg.grid, dtype=torch.bool, device=self.device)
        self.decoded_objects += latents.shape[0]
        if self._windowed:
            return self._windowed_occupancy(latents, centers, boxes, volumes)
        st = ObjectState(latents, centers, boxes, torch.zeros(len(latents), dtype=torch.long))
        with self._autocast():
            sigma = self.ae.densities(st, self.grid_points, volumes).float()
        return (sigma > self.kappa).reshape(-1, *self.cfg.grid)

    def _windowed_occupancy(self, latents: Tensor, centers: Tensor, boxes: Tensor, volumes: Tensor | None) -> Tensor:
        """``decode_occupancy`` reading the field only in the window of X_h that covers each hull box (a
        tenth of the grid for a box): the same points, the same reads, the same grid; the rest is empty
        because the density is 0 outside the box."""
        n = len(latents)
        D, H, W = self.cfg.grid
        # per axis (x: W, y: H, z: D), which lattice coordinates lie in each box, as _field_points tests it
        inside = [(ax >= boxes[:, None, 0, a]) & (ax <= boxes[:, None, 1, a]) for a, ax in enumerate(self._axes)]
        size = [int(m.sum(1).max()) for m in inside]
        occupancy = torch.zeros(n, D, H, W, dtype=torch.bool, device=self.device)
        if min(size) == 0:
            return occupancy
        index = []
        for m, k, length in zip(inside, size, (W, H, D), strict=True):
            start = m.to(torch.uint8).argmax(1).clamp(max=length - k)          # the first coordinate inside
            index.append(start[:, None] + torch.arange(k, device=self.device))  # (n, k)
        ix, iy, iz = index
        mx, my, mz = (m.gather(1, i) for m, i in zip(inside, index, strict=True))
        xs, ys, zs = (ax[i] for ax, i in zip(self._axes, index, strict=True))
        shape = (n, size[2], size[1], size[0])
        points = torch.stack([xs[:, None, None, :].expand(shape), ys[:, None, :, None].expand(shape),
                              zs[:, :, None, None].expand(shape)], dim=-1).reshape(n, -1, 3)
        local = points - centers.unsqueeze(1)               # the volume decoder is object-relative (config check)
        window = mz[:, :, None, None] & my[:, None, :, None] & mx[:, None, None, :]
        with self._autocast(), bf16_autocast(self.cfg.bf16, self.device):     # as object_sigma runs it
            sigma = self.ae.nerf.density(local, latents, volumes).float()
        hit = (sigma.reshape(shape) * window) > self.kappa
        b = torch.arange(n, device=self.device)[:, None, None, None]
        occupancy[b, iz[:, :, None, None], iy[:, None, :, None], ix[:, None, None, :]] = hit
        return occupancy

    def _com(self, occupancy: Tensor, fallback: Tensor) -> Tensor:
        occ = occupancy.flatten(1).float()
        n = occ.sum(1, keepdim=True)
        com = (occ @ self.grid_points) / n.clamp(min=1)
        return torch.where(n > 0, com, fallback)

    def footprint_radii(self, state: SceneState, quantile: float = 0.95) -> np.ndarray:
        """(m,) each node's footprint radius in m: the ``quantile`` of its occupied voxels' xy distances
        from its center of mass (0 where its grid is empty) — how far off its center a pusher touches it."""
        pts = self.grid_points[:, :2]
        out = np.zeros(len(state.labels))
        for i in range(len(out)):
            occ = state.occupancy[i].flatten()
            if bool(occ.any()):
                d = (pts[occ] - state.com[i, :2]).norm(dim=-1)
                out[i] = float(torch.quantile(d.float(), quantile))
        return out

    def centers(self, state: SceneState) -> Tensor:
        """(m, 3) centers of mass x_com(z_j) (docs/design.md)."""
        return state.com

    def occupancy(self, state: SceneState) -> Tensor:
        return state.occupancy

    @torch.no_grad()
    def render(self, state: SceneState, projection: Tensor, width: int, height: int) -> Tensor:
        """(H, W, 3) rendering from a camera (3, 4) at the model's resolution scale of ``projection``."""
        return self.ae.render_image(state.objects(), projection.to(self.device), width, height)

    # ----------------------------------------------------------------- actions
    @torch.no_grad()
    def transformed_pusher(self, pm: PusherModel, offsets: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """T(q)[z_a] for pure translations ``offsets`` (n, 3) of the pusher as encoded.

        The pusher's center and box move by the offset (snapped to ``offset_quantum``); its latent is
        Φ of the stored volume warped by the offset snapped to ``latent_quantum`` — with the
        object-relative NeRF the latent only carries shape and appearance, so a 1 cm lattice loses
        nothing visible and lets a tree reuse a few hundred latents. With the object-centered Φ input
        the volume moves with the pusher, so every offset has the same latent (Φ runs once), and a
        volume decoder decodes it once: each new offset only reads that density volume at X_h. All
        of it is memoised.

        Returns latents (n, k), centers (n, 3), boxes (n, 2, 3), occupancy (n, D, H, W)."""
        fine = torch.round(offsets / self.quantum).long()
        # Φ reading the pusher's own grid (object-centered) sees the same volume wherever it moves: one latent
        rigid = self.cfg.phi_input == 'object_centered'
        coarse = torch.zeros_like(fine) if rigid else torch.round(offsets / self.latent_quantum).long()
        fine_keys = [tuple(k) for k in fine.tolist()]
        coarse_keys = [tuple(k) for k in coarse.tolist()]
        memo = pm.memo if self.cache else {}
        z_memo = memo.setdefault('latent', {})
        occ_memo = memo.setdefault('occupancy', {})
        todo = list(dict.fromkeys(k for k in coarse_keys if k not in z_memo))
        if todo:
            s = torch.tensor(todo, dtype=torch.float32, device=self.device) * self.latent_quantum
            vol = self.ae.encoder.warped_volumes(pm.volume.expand(len(todo), -1, -1, -1, -1), s)
            z_memo.update(zip(todo, self.ae.encoder.Phi(vol), strict=True))
        z = torch.stack([z_memo[k] for k in coarse_keys])
        snapped = fine.float() * self.quantum
        centers, boxes = pm.center + snapped, pm.box + snapped.unsqueeze(1)
        todo = [i for i, k in enumerate(fine_keys) if (k, coarse_keys[i]) not in occ_memo]
        todo = list({(fine_keys[i], coarse_keys[i]): i for i in todo}.values())
        fresh = {}
        if todo:
            volumes = None
            if rigid and self.cfg.decoder == 'volume':      # decode the one latent once
                if 'density_volume' not in memo:
                    with self._autocast():
                        memo['density_volume'] = self.ae.nerf.decode(z[:1], density_only=True)
                volumes = memo['density_volume'].expand(len(todo), -1, -1, -1, -1)
            occ = self.decode_occupancy(z[todo], centers[todo], boxes[todo], volumes=volumes)
            fresh = {(fine_keys[i], coarse_keys[i]): occ[j] for j, i in enumerate(todo)}
        occ = torch.stack([occ_memo[key] if key in occ_memo else fresh[key]
                           for key in zip(fine_keys, coarse_keys, strict=True)])
        if self.cache and fresh:
            _bounded_update(occ_memo, fresh, pm.max_occupancy_memo)
        return z, centers, boxes, occ

    def _node_occupancy(self, pm: PusherModel | None, latents: Tensor, centers: Tensor, boxes: Tensor) -> Tensor:
        """``decode_occupancy`` of predicted objects (latents (n, k), centers (n, 3), boxes (n, 2, 3)) through the
        observation's memo of exact inputs (``PusherModel.memo``, key ('nodes', κ, bf16)): a repeat is not
        decoded again."""
        if not (self.cache and self.node_memo) or pm is None:
            return self.decode_occupancy(latents, centers, boxes)
        memo = pm.memo.setdefault(('nodes', self.kappa, self.bf16), {})     # grids depend on κ and precision too
        rows = torch.cat([latents.float(), centers.float(), boxes.flatten(1).float()], 1).cpu().numpy()
        keys = [row.tobytes() for row in rows]
        todo = list({key: i for i, key in enumerate(keys) if key not in memo}.values())
        fresh = {}
        if todo:
            fresh = dict(zip((keys[i] for i in todo), self.decode_occupancy(latents[todo], centers[todo], boxes[todo]),
                             strict=True))
        out = torch.stack([fresh[key] if key in fresh else memo[key] for key in keys])
        _bounded_update(memo, fresh, pm.max_occupancy_memo)
        return out

    @torch.no_grad()
    def place_pusher(self, state: SceneState, xy, template: PusherModel | None = None) -> SceneState:
        """The state with its pusher node set to T(q)[z_a] at a known position: the pusher's center of mass
        moved to ``xy`` (2,) m, the objects untouched.

        The robot knows where its pusher is (proprioception, or the last command it reached); the encoding
        of the pusher from the images is off by up to ~2 cm when boxes occlude it. ``template`` is a
        :class:`PusherModel` from another observation (e.g. a clean, unoccluded view) whose latent is used
        instead of this state's; by default the state's own.
        """
        if state.pusher < 0:
            raise ValueError('the scene has no pusher to place')
        pm = template if template is not None else state.pusher_model
        a = state.pusher
        zero = torch.zeros(1, 3, device=self.device)
        _, c0, _, occ0 = self.transformed_pusher(pm, zero)
        com0 = self._com(occ0, c0)[0]
        target = torch.as_tensor(np.asarray(xy, np.float32)[:2], device=self.device)
        offset = torch.cat([target - com0[:2], zero[0, 2:]]).unsqueeze(0)
        z, c, b, occ = self.transformed_pusher(pm, offset)
        latents, centers, boxes, occupancy, com = (t.clone() for t in (state.latents, state.centers, state.boxes,
                                                                       state.occupancy, state.com))
        latents[a], centers[a], boxes[a], occupancy[a] = z[0], c[0], b[0], occ[0]
        com[a] = self._com(occ, c)[0]
        return SceneState(latents, centers, boxes, state.labels, a, offset[0], occupancy, com, pm)

    @torch.no_grad()
    def step(self, state: SceneState, action: Tensor | np.ndarray | tuple) -> SceneState:
        """One prediction step: the pusher moves by ``action`` (dx, dy) meters, the GNN predicts the rest."""
        return self.step_batch([state], torch.as_tensor(np.asarray(action, np.float32)).view(1, 2))[0]

    @torch.no_grad()
    def step_batch(self, states: list[SceneState], actions: Tensor) -> list[SceneState]:
        """Algorithm 1 (lines 4-12) for B states with the same objects; actions (B, 2) pusher translations."""
        if self.dyn is None:
            raise RuntimeError('this WorldModel has no dynamics model')
        B = len(states)
        dev = self.device
        z0 = torch.stack([s.latents for s in states])                 # (B, m, k)
        c0 = torch.stack([s.centers for s in states])
        b0 = torch.stack([s.boxes for s in states])
        occ0 = torch.stack([s.occupancy for s in states])              # (B, m, D, H, W)
        m = z0.shape[1]
        a = states[0].pusher
        if a < 0:
            raise ValueError('the scene has no pusher to act with')
        actions = actions.to(dev).float()
        offsets = torch.stack([s.pusher_offset for s in states]) + torch.cat([actions, actions.new_zeros(B, 1)], 1)
        zp, cp, bp, occp = self.transformed_pusher(states[0].pusher_model, offsets)
        start = c0
        z0, c0, b0, occ0 = z0.clone(), c0.clone(), b0.clone(), occ0.clone()
        z0[:, a], c0[:, a], b0[:, a], occ0[:, a] = zp, cp, bp, occp
        graph = GraphState(z0, c0, torch.full((B,), a, dtype=torch.long, device=dev),
                           torch.ones(B, m, dtype=torch.bool, device=dev), start)
        cfg = self.dyn.cfg

        def current_occupancy(z: Tensor, c: Tensor, changed: Tensor) -> Tensor:
            """Occupancy of the nodes' current states; only changed free nodes are decoded again."""
            redo = changed.clone()
            redo[:, a] = False
            if not self.cache:
                redo[:] = True
                redo[:, a] = False
            occ = occ0.clone()
            if redo.any():
                bi, ni = redo.nonzero(as_tuple=True)
                boxes = b0[bi, ni] + (c[bi, ni] - c0[bi, ni]).unsqueeze(1)
                occ[bi, ni] = self._node_occupancy(states[0].pusher_model, z[bi, ni], c[bi, ni], boxes)
            return occ

        with self._autocast():
            if cfg.adjacency == 'estimated':
                def adjacency_fn(z, c, changed):
                    dilated = None                      # every pair reads the dilated grids
                    if cfg.dilate_pusher_only:
                        dilated = torch.zeros_like(changed)
                        dilated[:, a] = True
                    elif cfg.dilate_moved_only:
                        dilated = changed.clone()
                        dilated[:, a] = False
                    return adjacency_from_occupancy(current_occupancy(z, c, changed), cfg.inference_dilation,
                                                    dilated)
                z1, c1, _ = self.dyn(graph, adjacency_fn=adjacency_fn)
            elif cfg.adjacency == 'once':
                z1, c1, _ = self.dyn(graph, adjacency=adjacency_from_occupancy(occ0, cfg.train_dilation))
            else:
                z1, c1, _ = self.dyn(graph)
        z1, c1 = z1.to(z0.dtype), c1.to(c0.dtype)
        # the nodes whose state changed get their occupancy and center of mass decoded again
        moved = (z1 != z0).any(-1) | (c1 != c0).any(-1)
        moved[:, a] = False
        b1 = b0 + (c1 - c0).unsqueeze(2)
        occ1 = occ0
        if moved.any() or not self.cache:
            occ1 = current_occupancy(z1, c1, moved)
        com1 = torch.stack([self._com(occ1[i], c1[i]) for i in range(B)]) if not self.cache else None
        out = []
        for i, s in enumerate(states):
            if self.cache:
                com = s.com.clone()
                com[a] = self._com(occp[i:i + 1], cp[i:i + 1])[0]
                if moved[i].any():
                    idx = moved[i].nonzero()[:, 0]
                    com[idx] = self._com(occ1[i, idx], c1[i, idx])
            else:
                com = com1[i]
            out.append(SceneState(z1[i], c1[i], b1[i], s.labels, a, offsets[i], occ1[i], com, s.pusher_model))
        return out

    def rollout(self, state: SceneState, actions: np.ndarray) -> list[SceneState]:
        """Open-loop predictions for actions (T, 2): [state, s1, ..., sT]."""
        states = [state]
        for act in np.asarray(actions, np.float32):
            states.append(self.step(states[-1], act))
        return states

    def with_dynamics(self, **overrides) -> WorldModel:
        """The same model with other inference switches (e.g. ``adjacency='once'``, ``quasi_static=False``)."""
        net = PropagationNetwork(replace(self.dyn.cfg, **overrides))
        net.load_state_dict(self.dyn.state_dict())
        return WorldModel(self.ae, net, self.device, self.cache, self.quantum, self.latent_quantum, self.kappa,
                          self.bf16, self.refine_steps, self.refine_learning_rate, self.node_memo)

    def _autocast(self):
        """bf16 autocast for the GNN and the occupancy decoding when ``bf16`` (slower on AVX2-only CPUs)."""
        return bf16_autocast(self.bf16, self.device)
