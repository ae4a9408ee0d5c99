"""The conditional NeRF f(x, z) = (σ, c) of one object (paper Sec. 3.2, Appendix "Network Architectures")."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from nerfdyn_model.config import AutoencoderConfig
from nerfdyn_model.encoder import mlp


class ConditionalNeRF(nn.Module):
    """x → (positional encoding) → MLP_64, ⊕ z → hidden layers → σ (softplus), c (sigmoid).

    No view direction (the paper found it unnecessary). Coordinates are scaled so that the workspace
    spans [-1, 1] before the encoding.
    """

    def __init__(self, cfg: AutoencoderConfig):
        super().__init__()
        self.frequencies = cfg.positional_frequencies
        in_dim = 3 * (1 + 2 * self.frequencies)
        self.lift = mlp([in_dim, cfg.nerf_lift], last_activation=True)
        self.trunk = mlp([cfg.nerf_lift + cfg.latent_dim, *cfg.nerf_hidden], last_activation=True)
        self.sigma = nn.Linear(cfg.nerf_hidden[-1], 1)
        self.color = nn.Linear(cfg.nerf_hidden[-1], 3)
        lo, hi = torch.tensor(cfg.workspace_min), torch.tensor(cfg.workspace_max)
        self.register_buffer('scale', 2.0 / (hi - lo), persistent=False)

    def encode_position(self, x: Tensor) -> Tensor:
        x = x * self.scale
        if not self.frequencies:
            return x
        bands = (2.0 ** torch.arange(self.frequencies, device=x.device, dtype=x.dtype)) * math.pi
        angles = (x.unsqueeze(-1) * bands).flatten(-2)
        return torch.cat([x, torch.sin(angles), torch.cos(angles)], dim=-1)

    def forward(self, x: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """x (P, 3) NeRF-frame points, z (P, k) their object's latent → σ (P,), c (P, 3)."""
        h = self.trunk(torch.cat([self.lift(self.encode_position(x)), z], dim=-1))
        return F.softplus(self.sigma(h)).squeeze(-1), torch.sigmoid(self.color(h))
