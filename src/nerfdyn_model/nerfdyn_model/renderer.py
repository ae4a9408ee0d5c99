"""Compositional volume rendering (paper Sec. 3.2): σ = Σ_j σ_j, c = Σ_j σ_j c_j / σ.

Each object's NeRF is evaluated only where it may be non-zero: with ``hull_culling`` its density is
defined as f_σ · 1[x in its visual-hull box], so the samples outside the box are skipped (the fast
path) — ``dense=True`` evaluates every sample and multiplies by the indicator (the plain path, same
numbers, used to test the fast one).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from nerfdyn_model.config import AutoencoderConfig
from nerfdyn_model.encoder import ObjectState, bf16_autocast
from nerfdyn_model.geometry import ray_box_bounds


@dataclass
class RenderOutput:
    """rgb (R, 3) composite color (black background), opacity (R,), depth (R,) expected distance;
    object_opacity (m, R) each object's share of the opacity, A_j = Σ_k w_k σ_jk / σ_k (when asked)."""

    rgb: Tensor
    opacity: Tensor
    depth: Tensor
    object_opacity: Tensor | None = None


def sample_along_rays(near: Tensor, far: Tensor, n: int, jitter: bool) -> tuple[Tensor, Tensor]:
    """Stratified distances (R, n) in [near, far] and their interval lengths (R, n)."""
    u = torch.rand(near.shape[0], n, device=near.device, dtype=near.dtype) if jitter else \
        torch.full((near.shape[0], n), 0.5, device=near.device, dtype=near.dtype)
    edges = torch.arange(n, device=near.device, dtype=near.dtype)
    step = ((far - near) / n).unsqueeze(1)
    t = near.unsqueeze(1) + (edges + u) * step
    return t, step.expand(-1, n)


def _field_points(cfg: AutoencoderConfig, state: ObjectState, points: Tensor) -> tuple[Tensor, Tensor]:
    """World points (P, 3) as each object's field reads them (m, P, 3), and which lie in its hull box (m, P)."""
    m, P = state.latents.shape[0], points.shape[0]
    if cfg.hull_culling:
        inside = ((points.unsqueeze(0) >= state.boxes[:, None, 0]) &
                  (points.unsqueeze(0) <= state.boxes[:, None, 1])).all(-1)          # (m, P)
    else:
        inside = torch.ones(m, P, dtype=torch.bool, device=points.device)
    local = points.unsqueeze(0) - state.centers.unsqueeze(1) if cfg.nerf_input == 'object_relative' \
        else points.unsqueeze(0).expand(m, -1, -1)
    return local, inside


def object_sigma(field: nn.Module, cfg: AutoencoderConfig, state: ObjectState, points: Tensor,
                 volumes: Tensor | None = None) -> Tensor:
    """σ_j alone (m, P) at world points (P, 3), as ``object_densities`` gives it; a field that can
    compute density without color (the volume decoder's ``density``) does, from the objects' decoded
    density ``volumes`` (m, 1, D, H, W) when given."""
    if not hasattr(field, 'density'):
        return object_densities(field, cfg, state, points)[0]
    local, inside = _field_points(cfg, state, points)
    with bf16_autocast(cfg.bf16, points.device):
        sigma = field.density(local, state.latents, volumes)
    return sigma.float() * inside


def object_densities(field: nn.Module, cfg: AutoencoderConfig, state: ObjectState, points: Tensor,
                     dense: bool = False) -> tuple[Tensor, Tensor]:
    """σ_j and c_j of every object at every point.

    Args:
        field: the object field f (``ConditionalNeRF`` or ``VolumeField``).
        points: (P, 3) world points.
    Returns:
        sigma (m, P), color (m, P, 3) — zero outside an object's hull box when ``hull_culling``.
    """
    m, P = state.latents.shape[0], points.shape[0]
    local, inside = _field_points(cfg, state, points)
    autocast = bf16_autocast(cfg.bf16, points.device)
    if dense or not cfg.hull_culling:
        with autocast:
            s, c = field(local, state.latents)
        return s.float() * inside, c.float()
    if cfg.decoder == 'volume':
        return _read_volumes_in_boxes(field, state, local, inside, autocast)
    obj, idx = inside.nonzero(as_tuple=True)
    sigma = points.new_zeros(m, P)
    color = points.new_zeros(m, P, 3)
    if obj.numel():
        with autocast:
            s, c = field.forward_points(local[obj, idx], state.latents, obj)
        sigma = sigma.index_put((obj, idx), s.float())
        color = color.index_put((obj, idx), c.float())
    return sigma, color


def render_rays(field: nn.Module, cfg: AutoencoderConfig, state: ObjectState, origins: Tensor, dirs: Tensor,
                jitter: bool = False, dense: bool = False, object_opacity: bool = False) -> RenderOutput:
    """Render rays (R, 3) through the composed scene; samples only inside the workspace box X.
    ``object_opacity`` also returns each object's share of the opacity (occlusion-aware, no extra
    field calls)."""
    box_min = torch.tensor(cfg.workspace_min, device=origins.device)
    box_max = torch.tensor(cfg.workspace_max, device=origins.device)
    near, far, _ = ray_box_bounds(origins, dirs, box_min, box_max)
    t, delta = sample_along_rays(near, far, cfg.samples_per_ray, jitter)                     # (R, S)
    points = origins.unsqueeze(1) + t.unsqueeze(-1) * dirs.unsqueeze(1)                       # (R, S, 3)
    R, S = t.shape
    sigma_j, color_j = object_densities(field, cfg, state, points.reshape(-1, 3), dense)
    sigma = sigma_j.sum(0)                                                                    # (R*S,)
    color = (sigma_j.unsqueeze(-1) * color_j).sum(0) / sigma.clamp(min=1e-8).unsqueeze(-1)
    sigma, color = sigma.reshape(R, S), color.reshape(R, S, 3)
    alpha = 1.0 - torch.exp(-sigma * delta)
    transmittance = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], 1), 1)[:, :-1]
    weights = alpha * transmittance
    shares = None
    if object_opacity:
        share = sigma_j.reshape(-1, R, S) / sigma.clamp(min=1e-8).unsqueeze(0)
        shares = (weights.unsqueeze(0) * share).sum(-1)                                       # (m, R)
    return RenderOutput((weights.unsqueeze(-1) * color).sum(1), weights.sum(1), (weights * t).sum(1), shares)


def _read_volumes_in_boxes(field: nn.Module, state: ObjectState, local: Tensor, inside: Tensor,
                           autocast) -> tuple[Tensor, Tensor]:
    """The volume decoder's σ_j, c_j (m, P), (m, P, 3) read only at the points in each object's hull
    box (``inside`` (m, P); zeros elsewhere): each object decoded once, its box points packed first and
    padded to the largest count, so the trilinear reads (and their backward) skip the other ~90 %."""
    m, P = inside.shape
    counts = inside.sum(dim=1)
    width = int(counts.max()) if m else 0
    sigma, color = local.new_zeros(m, P), local.new_zeros(m, P, 3)
    if width == 0:
        return sigma, color
    order = torch.argsort(inside.to(torch.uint8), dim=1, descending=True, stable=True)[:, :width]   # (m, width)
    kept = (torch.arange(width, device=local.device) < counts.unsqueeze(1)).to(local.dtype)
    with autocast:
        s, c = field(torch.gather(local, 1, order.unsqueeze(-1).expand(-1, -1, 3)), state.latents)
    # padding entries point at points outside the box: they write the zeros those already hold
    sigma = sigma.scatter(1, order, s.float() * kept)
    color = color.scatter(1, order.unsqueeze(-1).expand(-1, -1, 3), c.float() * kept.unsqueeze(-1))
    return sigma, color
