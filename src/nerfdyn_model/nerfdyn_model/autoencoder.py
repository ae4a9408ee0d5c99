"""The compositional NeRF autoencoder: Ω encodes objects, the composed NeRFs render them back."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from nerfdyn_model.config import AutoencoderConfig
from nerfdyn_model.encoder import ObjectEncoder, ObjectState
from nerfdyn_model.field import object_field
from nerfdyn_model.geometry import pixel_rays
from nerfdyn_model.renderer import RenderOutput, object_sigma, render_rays


@dataclass
class TrainingSample:
    """One training step's input: a scene seen by V views, a target view and rays in it.

    Attributes:
        images: (V, 3, H, W) float in [0, 1]; labels: (V, H, W) long; projections: (V, 3, 4).
        object_labels: (m,) labels of the objects to encode (pusher included).
        encoder_views: (V',) indices of the views the encoder sees.
        ray_views: (R,) the view each ray belongs to.
        pixels: (R, 2) ray pixels (column, row) in the dilated union masks of their views.
        target_rgb: (R, 3) I ∘ M_tot at those pixels.
        target_labels: (R,) the label image at those pixels (0 background), for the silhouette loss.
    """

    images: Tensor
    labels: Tensor
    projections: Tensor
    object_labels: Tensor
    encoder_views: Tensor
    ray_views: Tensor
    pixels: Tensor
    target_rgb: Tensor
    target_labels: Tensor | None = None

    def to(self, device) -> TrainingSample:
        moved = {k: (v.to(device) if isinstance(v, Tensor) else v) for k, v in self.__dict__.items()}
        return TrainingSample(**moved)


class CompositionalAutoencoder(nn.Module):
    def __init__(self, cfg: AutoencoderConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = ObjectEncoder(cfg)
        self.nerf = object_field(cfg)          # f: the paper's MLP or the volume decoder

    # ----------------------------------------------------------------- encode
    def encode(self, images: Tensor, labels: Tensor, projections: Tensor, object_labels: Tensor) -> ObjectState:
        """Ω: (V, 3, H, W) images, (V, H, W) labels, (V, 3, 4) cameras, (m,) object labels → state."""
        return self.encoder(images, labels, projections, object_labels)

    # ----------------------------------------------------------------- decode
    def render_pixels(self, state: ObjectState, projection: Tensor, pixels: Tensor, jitter: bool = False,
                      dense: bool = False) -> RenderOutput:
        """Render pixels (R, 2) of one camera (3, 4)."""
        origins, dirs = pixel_rays(projection, pixels)
        return render_rays(self.nerf, self.cfg, state, origins, dirs, jitter=jitter, dense=dense)

    def render_view_pixels(self, state: ObjectState, projections: Tensor, ray_views: Tensor, pixels: Tensor,
                           jitter: bool = False, dense: bool = False, object_opacity: bool = False) -> RenderOutput:
        """Render pixels (R, 2) of several cameras (V, 3, 4); ``ray_views`` (R,) says whose."""
        origins, dirs = pixels.new_zeros(len(pixels), 3), pixels.new_zeros(len(pixels), 3)
        for v in ray_views.unique().tolist():
            sel = ray_views == v
            o, d = pixel_rays(projections[v], pixels[sel])
            origins[sel], dirs[sel] = o, d
        return render_rays(self.nerf, self.cfg, state, origins, dirs, jitter=jitter, dense=dense,
                           object_opacity=object_opacity)

    @torch.no_grad()
    def render_image(self, state: ObjectState, projection: Tensor, width: int, height: int,
                     chunk: int = 8192) -> Tensor:
        """(H, W, 3) rendering of the state from a camera (black background)."""
        rows, cols = torch.meshgrid(torch.arange(height), torch.arange(width), indexing='ij')
        pixels = torch.stack([cols.reshape(-1), rows.reshape(-1)], dim=1).to(projection.device)
        out = [self.render_pixels(state, projection, pixels[i:i + chunk]).rgb for i in range(0, len(pixels), chunk)]
        return torch.cat(out).reshape(height, width, 3)

    def densities(self, state: ObjectState, points: Tensor, volumes: Tensor | None = None) -> Tensor:
        """(m, P) σ_j at world points (P, 3) (``volumes``: the volume decoder's density volumes of the
        latents, (m, 1, D, H, W), when already decoded)."""
        return object_sigma(self.nerf, self.cfg, state, points, volumes)

    @torch.no_grad()
    def occupancy(self, state: ObjectState) -> Tensor:
        """(m, D, H, W) bool occupancy grids [σ(X_h, z_j) > κ]."""
        pts = self.encoder.grid_points.reshape(-1, 3)
        return (self.densities(state, pts) > self.cfg.density_threshold).reshape(-1, *self.cfg.grid)

    @torch.no_grad()
    def centers_of_mass(self, state: ObjectState) -> Tensor:
        """(m, 3) x_com(z_j): mean of the voxel centers where σ > κ (NaN for an empty grid)."""
        occ = self.occupancy(state).reshape(len(state.latents), -1).float()
        pts = self.encoder.grid_points.reshape(-1, 3)
        return (occ @ pts) / occ.sum(1, keepdim=True)

    # ----------------------------------------------------------------- train
    def forward(self, sample: TrainingSample | list[TrainingSample], dense: bool = False) -> tuple[Tensor, Tensor]:
        """The training loss of a sample (or of several scenes' samples: one forward, so that
        DistributedDataParallel sees one per backward) and the rendered rgb (R, 3) in the samples'
        order. The loss is the mean squared error over all their rays, plus ``silhouette_weight`` ·
        the mean silhouette BCE when that weight is > 0."""
        samples = sample if isinstance(sample, list) else [sample]
        with_silhouette = self.cfg.silhouette_weight > 0
        rgb, target, silhouettes = [], [], []
        for s in samples:
            v = s.encoder_views
            state = self.encode(s.images[v], s.labels[v], s.projections[v], s.object_labels)
            out = self.render_view_pixels(state, s.projections, s.ray_views, s.pixels, jitter=self.training,
                                          dense=dense, object_opacity=with_silhouette)
            rgb.append(out.rgb)
            target.append(s.target_rgb)
            if with_silhouette:
                silhouettes.append(silhouette_loss(out.object_opacity, s.target_labels, s.object_labels))
        rgb_all = torch.cat(rgb)
        loss = ((rgb_all - torch.cat(target)) ** 2).mean()
        if with_silhouette:
            loss = loss + self.cfg.silhouette_weight * torch.stack(silhouettes).mean()
        return loss, rgb_all


def state_loss(model: CompositionalAutoencoder, state: ObjectState, sample: TrainingSample,
               silhouette_weight: float) -> Tensor:
    """The training loss of one sample's rays rendered from a given state (the encoder's or free latents):
    the mean squared color error, plus ``silhouette_weight`` · the silhouette BCE when it is > 0."""
    out = model.render_view_pixels(state, sample.projections, sample.ray_views, sample.pixels, jitter=True,
                                   object_opacity=silhouette_weight > 0)
    loss = ((out.rgb - sample.target_rgb) ** 2).mean()
    if silhouette_weight > 0:
        loss = loss + silhouette_weight * silhouette_loss(out.object_opacity, sample.target_labels, state.labels)
    return loss


def silhouette_loss(object_opacity: Tensor, ray_labels: Tensor, object_labels: Tensor) -> Tensor:
    """Mean BCE of each object's opacity share A_j (m, R) against its own mask M_j at the rays
    (``ray_labels`` (R,) == ``object_labels`` (m,)): near 0 when the render's silhouettes match the
    masks, large where an object is drawn on another's pixels, on background or missing."""
    if ray_labels is None:
        raise ValueError('the silhouette loss needs TrainingSample.target_labels')
    masks = (ray_labels.unsqueeze(0) == object_labels.unsqueeze(1)).to(object_opacity.dtype)
    return F.binary_cross_entropy(object_opacity.clamp(1e-5, 1 - 1e-5), masks)


def psnr(mse: float) -> float:
    """PSNR in dB of a mean squared error on [0, 1] images."""
    import math

    return float('inf') if mse <= 0 else -10.0 * math.log10(mse)
