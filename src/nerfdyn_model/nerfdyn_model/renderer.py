"""Compositional volume rendering (paper Sec. 3.2): σ = Σ_j σ_j, c = Σ_j σ_j c_j / σ.

Each object's NeRF is evaluated only where it may be non-zero: with ``hull_culling`` its density is
defined as f_σ · 1[x in its visual-hull box], so the samples outside the box are skipped (the fast
path) — ``dense=True`` evaluates every sample and multiplies by the indicator (the plain path, same
numbers, used to test the fast one).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from nerfdyn_model.config import AutoencoderConfig
from nerfdyn_model.encoder import ObjectState, bf16_autocast
from nerfdyn_model.field import ConditionalNeRF
from nerfdyn_model.geometry import ray_box_bounds


@dataclass
class RenderOutput:
    """rgb (R, 3) composite color (black background), opacity (R,), depth (R,) expected distance."""

    rgb: Tensor
    opacity: Tensor
    depth: Tensor


def sample_along_rays(near: Tensor, far: Tensor, n: int, jitter: bool) -> tuple[Tensor, Tensor]:
    """Stratified distances (R, n) in [near, far] and their interval lengths (R, n)."""
    u = torch.rand(near.shape[0], n, device=near.device, dtype=near.dtype) if jitter else \
        torch.full((near.shape[0], n), 0.5, device=near.device, dtype=near.dtype)
    edges = torch.arange(n, device=near.device, dtype=near.dtype)
    step = ((far - near) / n).unsqueeze(1)
    t = near.unsqueeze(1) + (edges + u) * step
    return t, step.expand(-1, n)


def object_densities(nerf: ConditionalNeRF, cfg: AutoencoderConfig, state: ObjectState, points: Tensor,
                     dense: bool = False) -> tuple[Tensor, Tensor]:
    """σ_j and c_j of every object at every point.

    Args:
        points: (P, 3) world points.
    Returns:
        sigma (m, P), color (m, P, 3) — zero outside an object's hull box when ``hull_culling``.
    """
    m, P = state.latents.shape[0], points.shape[0]
    if cfg.hull_culling:
        inside = ((points.unsqueeze(0) >= state.boxes[:, None, 0]) &
                  (points.unsqueeze(0) <= state.boxes[:, None, 1])).all(-1)          # (m, P)
    else:
        inside = torch.ones(m, P, dtype=torch.bool, device=points.device)
    local = points.unsqueeze(0) - state.centers.unsqueeze(1) if cfg.nerf_input == 'object_relative' \
        else points.unsqueeze(0).expand(m, -1, -1)
    autocast = bf16_autocast(cfg.bf16, points.device)
    if dense or not cfg.hull_culling:
        with autocast:
            s, c = nerf(local.reshape(-1, 3), state.latents.unsqueeze(1).expand(-1, P, -1).reshape(m * P, -1))
        s, c = s.float().reshape(m, P), c.float().reshape(m, P, 3)
        return s * inside, c
    obj, idx = inside.nonzero(as_tuple=True)
    sigma = points.new_zeros(m, P)
    color = points.new_zeros(m, P, 3)
    if obj.numel():
        with autocast:
            s, c = nerf(local[obj, idx], state.latents[obj])
        sigma = sigma.index_put((obj, idx), s.float())
        color = color.index_put((obj, idx), c.float())
    return sigma, color


def render_rays(nerf: ConditionalNeRF, cfg: AutoencoderConfig, state: ObjectState, origins: Tensor, dirs: Tensor,
                jitter: bool = False, dense: bool = False) -> RenderOutput:
    """Render rays (R, 3) through the composed scene; samples only inside the workspace box X."""
    box_min = torch.tensor(cfg.workspace_min, device=origins.device)
    box_max = torch.tensor(cfg.workspace_max, device=origins.device)
    near, far, _ = ray_box_bounds(origins, dirs, box_min, box_max)
    t, delta = sample_along_rays(near, far, cfg.samples_per_ray, jitter)                     # (R, S)
    points = origins.unsqueeze(1) + t.unsqueeze(-1) * dirs.unsqueeze(1)                       # (R, S, 3)
    R, S = t.shape
    sigma_j, color_j = object_densities(nerf, cfg, state, points.reshape(-1, 3), dense)
    sigma = sigma_j.sum(0)                                                                    # (R*S,)
    color = (sigma_j.unsqueeze(-1) * color_j).sum(0) / sigma.clamp(min=1e-8).unsqueeze(-1)
    sigma, color = sigma.reshape(R, S), color.reshape(R, S, 3)
    alpha = 1.0 - torch.exp(-sigma * delta)
    transmittance = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], 1), 1)[:, :-1]
    weights = alpha * transmittance
    return RenderOutput((weights.unsqueeze(-1) * color).sum(1), weights.sum(1), (weights * t).sum(1))
