"""The implicit object encoder Ω (paper Sec. 3.1): E, the object feature function y_j and Φ.

E(I^i, K^i(x)) does not depend on the object, only the view masks select which views count for
y_j; so E is evaluated once per view and point, and every object's y_j is a masked mean of the same
features — the paper's formula, computed once instead of once per object.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from nerfdyn_model.config import AutoencoderConfig
from nerfdyn_model.geometry import inverse_transform_points, project, quaternion_to_matrix, voxel_centers


def bf16_autocast(enabled: bool, device: torch.device | str):
    """bf16 autocast on ``device``'s type when ``enabled`` (fast with AMX; AVX2-only CPUs emulate it)."""
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16) if enabled else nullcontext()


def mlp(sizes: list[int], last_activation: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_activation:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


@dataclass
class ViewSamples:
    """What the views see at N points.

    Attributes:
        features: (V, N, n_o) E(I^i, K^i(x)) where the view's label is an object, 0 elsewhere.
        labels: (V, N) long: the label image at the projection (-1 outside the image or behind).
    """

    features: Tensor
    labels: Tensor


def image_cnn(channels: int) -> nn.Sequential:
    """Three 3 × 3 convolutions (3 → channels → channels → channels): each pixel's features see 7 × 7 pixels."""
    return nn.Sequential(nn.Conv2d(3, channels, 3, padding=1), nn.ReLU(inplace=True),
                         nn.Conv2d(channels, channels, 3, padding=1), nn.ReLU(inplace=True),
                         nn.Conv2d(channels, channels, 3, padding=1))


class FeatureEncoder(nn.Module):
    """E: bilinear RGB at (u, v) ⊕ MLP_32(u, v, d) [⊕ bilinear CNN features at (u, v)] → MLP → n_o.

    The CNN's features (``image_features`` > 0) enter the head after the coordinate features, so a model
    grown from one without them (their head columns zero) starts as that model's function."""

    def __init__(self, cfg: AutoencoderConfig):
        super().__init__()
        self.coord = mlp([3, cfg.coord_features], last_activation=True)
        self.cnn = image_cnn(cfg.image_features) if cfg.image_features else None
        self.head = mlp([3 + cfg.coord_features + cfg.image_features, *cfg.encoder_hidden, cfg.feature_dim])
        self.bf16 = cfg.bf16                      # the MLPs only: projections and labels stay fp32

    def forward(self, images: Tensor, labels: Tensor, projections: Tensor, points: Tensor,
                every_pair: bool = False) -> ViewSamples:
        """images (V, 3, H, W) in [0, 1]; labels (V, H, W) long; projections (V, 3, 4); points (N, 3).

        E is evaluated where a view sees an object there (points read for one object each:
        ``pooled``). ``every_pair`` evaluates it at every (view, point) (the plain path the tests
        compare the fast one with; features there are E's values instead of 0)."""
        V = images.shape[0]
        rgb, coords, lab = self._inputs(images, labels, projections, points)
        # y_j only averages E where a view's label is an object (label > 0), so E runs on those pairs
        # alone (~20 % of them): the same y_j, forward and backward, at a fifth of the cost
        if every_pair:
            return ViewSamples(self._features(rgb, coords), lab)
        seen = (lab > 0).nonzero(as_tuple=True)
        feats = self._features(rgb[seen], coords[seen])
        return ViewSamples(feats.new_zeros(V, points.shape[0], feats.shape[-1]).index_put(seen, feats), lab)

    def pooled(self, images: Tensor, labels: Tensor, projections: Tensor, points: Tensor,
               wanted: Tensor) -> tuple[Tensor, Tensor]:
        """y at points (N, 3) each read for one object ``wanted`` (N,): the mean of E over the views whose
        label there is that object, (N, n_o) (0 where none is), and how many views that is, (N,).

        What ``object_features`` gives for one object from ``forward(..., every_pair=True)`` at its points,
        without a (V, N, n_o) tensor: E runs on the seen pairs only and an index_add sums them per point (a
        third of a training step less on a CPU)."""
        rgb, coords, lab = self._inputs(images, labels, projections, points)
        seen = lab == wanted
        view, point = seen.nonzero(as_tuple=True)
        feats = self._features(rgb[view, point], coords[view, point])
        count = seen.sum(dim=0).to(feats.dtype)
        y = feats.new_zeros(points.shape[0], feats.shape[-1]).index_add(0, point, feats)
        return y / count.clamp(min=1).unsqueeze(-1), count

    def _inputs(self, images: Tensor, labels: Tensor, projections: Tensor,
                points: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """E's inputs at every (view, point): (V, N, 3 + image_features) bilinear colors (and CNN features),
        (V, N, 3) (u, v, d), (V, N) labels."""
        norm, depth, lab = self.point_labels(labels, projections, points)
        pixels = images if self.cnn is None else torch.cat([images, self.cnn(images)], dim=1)
        rgb = F.grid_sample(pixels, norm.unsqueeze(1), mode='bilinear', padding_mode='zeros',
                            align_corners=False).squeeze(2).transpose(1, 2)          # (V, N, 3 [+ c])
        return rgb, torch.cat([norm, depth.unsqueeze(-1)], dim=-1), lab

    @staticmethod
    def point_labels(labels: Tensor, projections: Tensor, points: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Where the views see points (N, 3): (V, N, 2) image coordinates in [-1, 1], (V, N) depths and
        (V, N) labels (-1 outside the image or behind the camera)."""
        V, H, W = labels.shape
        uv, depth = project(points, projections)                                    # (V, N, 2), (V, N)
        norm = torch.stack([(uv[..., 0] + 0.5) / W * 2 - 1, (uv[..., 1] + 0.5) / H * 2 - 1], dim=-1)
        col, row = uv[..., 0].round().long(), uv[..., 1].round().long()
        inside = (depth > 0) & (col >= 0) & (col < W) & (row >= 0) & (row < H)
        flat = (row.clamp(0, H - 1) * W + col.clamp(0, W - 1))
        lab = torch.gather(labels.reshape(V, -1), 1, flat)
        return norm, depth, torch.where(inside, lab, torch.full_like(lab, -1))

    def _features(self, rgb: Tensor, coords: Tensor) -> Tensor:
        """(..., 3 [+ c]) colors (and CNN features) and (..., 3) (u, v, d) → (..., n_o) fp32."""
        with bf16_autocast(self.bf16, rgb.device):
            return self.head(torch.cat([rgb[..., :3], self.coord(coords), rgb[..., 3:]], dim=-1)).float()


def object_features(samples: ViewSamples, object_labels: Tensor) -> tuple[Tensor, Tensor]:
    """y_j at the sampled points for every object j (mean of E over the views whose mask holds x).

    Args:
        samples: features (V, N, n_o) and labels (V, N) at points every object reads (each object's own
            points: ``FeatureEncoder.pooled``).
        object_labels: (m,) the objects' labels in the label images.
    Returns:
        y: (m, N, n_o) (0 where no view sees the object); fraction: (m, N) share of views that do.
    """
    labels, features = samples.labels.unsqueeze(1), samples.features.unsqueeze(1)
    hits = (labels == object_labels.view(1, -1, 1)).to(features.dtype)                              # (V, m, N)
    count = hits.sum(dim=0)                                                                           # (m, N)
    # A broadcast sum over views: einsum's bmm path here costs ~10x more, forward and backward.
    y = (hits.unsqueeze(-1) * features).sum(0) / count.clamp(min=1).unsqueeze(-1)
    return y, count / labels.shape[0]


class VolumeEncoder(nn.Module):
    """Φ: 3 Conv3d (kernel 3) with the configured strides, flatten, dense layers → z ∈ R^k."""

    def __init__(self, cfg: AutoencoderConfig):
        super().__init__()
        in_ch = cfg.feature_dim + (1 if cfg.mask_channel else 0)
        convs: list[nn.Module] = []
        size = list(cfg.grid)
        for ch, stride in zip(cfg.phi_channels, cfg.phi_strides, strict=True):
            convs += [nn.Conv3d(in_ch, ch, 3, stride=stride, padding=1), nn.ReLU(inplace=True)]
            in_ch = ch
            size = [(s + 2 - 3) // stride + 1 for s in size]
        self.convs = nn.Sequential(*convs)
        self.dense = mlp([in_ch * size[0] * size[1] * size[2], *cfg.phi_dense, cfg.latent_dim])
        self.bf16 = cfg.bf16

    def forward(self, volume: Tensor) -> Tensor:
        """volume (m, C, D, H, W) → (m, k)."""
        # channels-last convolutions: 1.5x faster on this CPU, forward and backward (same values, the
        # flatten reads them in the logical C, D, H, W order)
        volume = volume.contiguous(memory_format=torch.channels_last_3d)
        with bf16_autocast(self.bf16, volume.device):
            return self.dense(self.convs(volume).flatten(1)).float()


@dataclass
class ObjectState:
    """Encoded objects.

    Attributes:
        latents: (m, k) z_j.
        centers: (m, 3) visual-hull box centers (the NeRF's origin when ``nerf_input='object_relative'``).
        boxes: (m, 2, 3) visual-hull boxes [min, max] (where the object's density may be non-zero).
        labels: (m,) the objects' labels.
    """

    latents: Tensor
    centers: Tensor
    boxes: Tensor
    labels: Tensor

    def select(self, index) -> ObjectState:
        return ObjectState(self.latents[index], self.centers[index], self.boxes[index], self.labels[index])


class ObjectEncoder(nn.Module):
    """Ω: posed images + label images → one latent per object (and its visual-hull box)."""

    def __init__(self, cfg: AutoencoderConfig):
        super().__init__()
        self.cfg = cfg
        self.E = FeatureEncoder(cfg)
        self.Phi = VolumeEncoder(cfg)
        self.register_buffer('grid_points', voxel_centers(cfg.workspace_min, cfg.workspace_max, cfg.grid),
                             persistent=False)
        lo, hi = torch.tensor(cfg.workspace_min), torch.tensor(cfg.workspace_max)
        self.register_buffer('voxel_size', (hi - lo) / torch.tensor(cfg.grid[::-1], dtype=torch.float32),
                             persistent=False)
        # Φ's lattice around an object center (object_centered): X_h's own, or a smaller box, same voxels
        half = torch.tensor(cfg.phi_extent) / 2 if cfg.phi_extent else (hi - lo) / 2
        self.register_buffer('phi_offsets', voxel_centers(-half, half, cfg.grid).reshape(-1, 3), persistent=False)

    def forward(self, images: Tensor, labels: Tensor, projections: Tensor, object_labels: Tensor) -> ObjectState:
        """images (V, 3, H, W) in [0, 1]; labels (V, H, W) long; projections (V, 3, 4); object_labels (m,)."""
        return self.encode_with_volumes(images, labels, projections, object_labels)[0]

    def phi_points(self, centers: Tensor) -> Tensor:
        """(m, N, 3) where Φ reads y_j with ``phi_input='object_centered'``: Φ's lattice (X_h's, or one
        over ``phi_extent``) moved onto each center."""
        return self.phi_offsets.unsqueeze(0) + centers.unsqueeze(1)

    def centered_volumes(self, images: Tensor, labels: Tensor, projections: Tensor, object_labels: Tensor,
                         points: Tensor) -> Tensor:
        """(m, C, D, H, W) Φ's input for object j read at its own points (m, N, 3) (one E call for all)."""
        m, N = points.shape[:2]
        y, count = self.E.pooled(images, labels, projections, points.reshape(-1, 3), object_labels.repeat_interleave(N))
        # a reshape, not slices (a slice's backward zero-fills the whole tensor)
        return self._phi_input(y.reshape(m, N, -1), count.reshape(m, N) / labels.shape[0])

    def transformed(self, images: Tensor, labels: Tensor, projections: Tensor, state: ObjectState,
                    q: Tensor) -> ObjectState:
        """T(q)[z_j] = Φ(y_j(R(q)^T(X_h - s(q)))) for the objects of ``state`` (paper Eq. 9)."""
        R = quaternion_to_matrix(q[3:7])
        centers = state.centers @ R.T + q[:3]
        if self.cfg.phi_input == 'workspace':
            pts = inverse_transform_points(self.grid_points.reshape(-1, 3), q)
            z = self._latents(self.E(images, labels, projections, pts), state.labels)
        else:   # the grid around the moved center, read where it was before the move
            pts = inverse_transform_points(self.phi_points(centers).reshape(-1, 3), q).reshape(len(centers), -1, 3)
            z = self.Phi(self.centered_volumes(images, labels, projections, state.labels, pts))
        corners = _box_corners(state.boxes) @ R.T + q[:3]                          # (m, 8, 3)
        boxes = torch.stack([corners.amin(dim=1), corners.amax(dim=1)], dim=1)
        return ObjectState(z, centers, boxes, state.labels)

    def _latents(self, samples: ViewSamples, object_labels: Tensor) -> Tensor:
        return self.Phi(self.volumes(samples, object_labels))

    def volumes(self, samples: ViewSamples, object_labels: Tensor) -> Tensor:
        """(m, C, D, H, W) Φ's input on X_h: y_j (and the mask fraction channel) for every object."""
        return self._phi_input(*object_features(samples, object_labels))

    def _phi_input(self, y: Tensor, fraction: Tensor) -> Tensor:
        """y (m, N, C) and the view fraction (m, N) on Φ's lattice → Φ's input (m, C (+1), D, H, W)."""
        D, H, W = self.cfg.grid
        vol = y.transpose(1, 2).reshape(len(y), -1, D, H, W)
        if self.cfg.mask_channel:
            vol = torch.cat([vol, fraction.reshape(-1, 1, D, H, W)], dim=1)
        return vol

    def encode_with_volumes(self, images: Tensor, labels: Tensor, projections: Tensor,
                            object_labels: Tensor) -> tuple[ObjectState, Tensor]:
        """Like ``forward``, also returning Φ's input volumes (m, C, D, H, W) (kept to warp for T(q))."""
        grid = self.grid_points.reshape(-1, 3)
        if self.cfg.phi_input == 'workspace':
            samples = self.E(images, labels, projections, grid)
            boxes = self.hull_boxes(samples.labels, object_labels)
            vol = self.volumes(samples, object_labels)
            centers = boxes.mean(dim=1)
        else:   # the hull needs only the labels on X_h; E runs on each object's own grid
            boxes = self.hull_boxes(self.E.point_labels(labels, projections, grid)[2], object_labels)
            centers = boxes.mean(dim=1)
            vol = self.centered_volumes(images, labels, projections, object_labels, self.phi_points(centers))
        return ObjectState(self.Phi(vol), centers, boxes, object_labels), vol

    def warped_volumes(self, volumes: Tensor, translations: Tensor) -> Tensor:
        """The volumes of objects moved by ``translations`` (n, 3) m: vol'(x) = vol(x - s), trilinear.

        This is y_j(X_h - s) read from the stored volume instead of re-projecting the images: the same
        T(q) up to interpolation, at the cost of one grid_sample (volumes (n, C, D, H, W)). Planar
        translations (the pusher's actions) leave z on the voxel centers, so a 2-D bilinear grid_sample
        over the (C·D) planes gives the same values as the trilinear one, ~3x faster."""
        if self.cfg.phi_input == 'object_centered':
            return volumes        # the grid moves with the object: a translation leaves its volume as it was
        lo = torch.tensor(self.cfg.workspace_min, device=volumes.device)
        hi = torch.tensor(self.cfg.workspace_max, device=volumes.device)
        if bool((translations[:, 2] == 0).all()):
            n, C, D, H, W = volumes.shape
            pts = self.grid_points[0, :, :, :2].unsqueeze(0) - translations[:, None, None, :2]   # (n, H, W, 2) xy
            grid = (pts - lo[:2]) / (hi[:2] - lo[:2]) * 2 - 1
            planes = F.grid_sample(volumes.reshape(n, C * D, H, W), grid, mode='bilinear', padding_mode='zeros',
                                   align_corners=False)
            return planes.reshape(n, C, D, H, W)
        pts = self.grid_points.unsqueeze(0) - translations.view(-1, 1, 1, 1, 3)      # (n, D, H, W, 3) xyz
        grid = (pts - lo) / (hi - lo) * 2 - 1
        return F.grid_sample(volumes, grid, mode='bilinear', padding_mode='zeros', align_corners=False)

    def hull_boxes(self, point_labels: Tensor, object_labels: Tensor) -> Tensor:
        """(m, 2, 3) visual-hull boxes on X_h: voxels no view sees as background, inside the object's
        mask in >= ``hull_min_views`` views (or the most views available), dilated by one voxel."""
        carved = (point_labels == 0).any(dim=0)                                    # (N,)
        hits = (point_labels.unsqueeze(0) == object_labels.view(-1, 1, 1)).sum(dim=1)  # (m, N)
        need = hits.amax(dim=1).clamp(max=self.cfg.hull_min_views).clamp(min=1)
        inside = (hits >= need.unsqueeze(1)) & ~carved
        inside = torch.where(inside.any(dim=1, keepdim=True), inside, hits >= need.unsqueeze(1))
        pts = self.grid_points.reshape(-1, 3)
        big = torch.tensor(1e3)
        lo = torch.where(inside.unsqueeze(-1), pts, big).amin(dim=1)
        hi = torch.where(inside.unsqueeze(-1), pts, -big).amax(dim=1)
        half = self.voxel_size * 1.5                                                # half a voxel + one voxel
        ws_lo = torch.tensor(self.cfg.workspace_min, device=pts.device)
        ws_hi = torch.tensor(self.cfg.workspace_max, device=pts.device)
        return torch.stack([torch.maximum(lo - half, ws_lo), torch.minimum(hi + half, ws_hi)], dim=1)


def _box_corners(boxes: Tensor) -> Tensor:
    """(m, 8, 3) corners of (m, 2, 3) boxes."""
    idx = torch.tensor([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], device=boxes.device)
    return torch.stack([boxes[:, idx[:, a], a] for a in range(3)], dim=-1)
