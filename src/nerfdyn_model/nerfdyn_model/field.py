"""The object field f(x, z) = (σ, c) of one object (paper Sec. 3.2, Appendix "Network Architectures").

Two decoders share one interface, ``field(points, latents)`` with points (m, P, 3) in each object's
NeRF frame and latents (m, k) → σ (m, P), c (m, P, 3):

- ``ConditionalNeRF``: the paper's MLP, evaluated point by point (z at the input, or FiLM on every
  hidden layer); it also takes per-point latents (``forward_points``) for the sparse hull-culled path.
- ``VolumeField``: z decoded once into an RGB-σ voxel grid around the object (3D transposed
  convolutions, as Neural Volumes renders a latent code), read by trilinear sampling.
"""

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
    spans [-1, 1] before the encoding. With ``nerf_conditioning='film'`` z is not concatenated;
    instead each hidden layer's output h becomes h · (1 + γ_l(z)) + β_l(z) (γ, β linear in z,
    initialised to 0, so training starts from the unmodulated network).
    """

    def __init__(self, cfg: AutoencoderConfig):
        super().__init__()
        self.frequencies = cfg.positional_frequencies
        self.film = cfg.nerf_conditioning == 'film'
        in_dim = 3 * (1 + 2 * self.frequencies)
        self.lift = mlp([in_dim, cfg.nerf_lift], last_activation=True)
        first = cfg.nerf_lift if self.film else cfg.nerf_lift + cfg.latent_dim
        self.trunk = mlp([first, *cfg.nerf_hidden], last_activation=True)
        if self.film:
            self.modulation = nn.Linear(cfg.latent_dim, 2 * sum(cfg.nerf_hidden))
            nn.init.zeros_(self.modulation.weight)
            nn.init.zeros_(self.modulation.bias)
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

    def forward_points(self, x: Tensor, z: Tensor, index: Tensor) -> tuple[Tensor, Tensor]:
        """x (P, 3) NeRF-frame points of objects ``index`` (P,) with latents z (m, k) → σ (P,), c (P, 3).

        What depends on z alone (FiLM's γ, β) is computed once per object and gathered per point."""
        lifted = self.lift(self.encode_position(x))
        if not self.film:
            h = self.trunk(torch.cat([lifted, z[index]], dim=-1))
        else:
            # points come grouped by object (index sorted): modulate each object's rows with a broadcast
            # instead of gathering a (P, 2·Σhidden) tensor, whose backward scatter costs more than the MLP
            gamma_beta = self.modulation(z)                                        # (m, 2·Σ hidden)
            counts = torch.bincount(index, minlength=len(z)).tolist()
            if bool((index[1:] < index[:-1]).any()):
                raise ValueError('forward_points with FiLM needs the points grouped by object (sorted index)')
            h, at = lifted, 0
            for layer in self.trunk:
                h = layer(h)
                if isinstance(layer, nn.ReLU):
                    n = h.shape[-1]
                    h = torch.cat([torch.addcmul(gamma_beta[j, at + n:at + 2 * n], rows, 1 + gamma_beta[j, at:at + n])
                                   for j, rows in enumerate(h.split(counts)) if len(rows)])
                    at += 2 * n
        return F.softplus(self.sigma(h)).squeeze(-1), torch.sigmoid(self.color(h))

    def forward(self, x: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """x (m, P, 3), z (m, k) → σ (m, P), c (m, P, 3)."""
        m, P = x.shape[:2]
        index = torch.arange(m, device=x.device).repeat_interleave(P)
        s, c = self.forward_points(x.reshape(-1, 3), z, index)
        return s.reshape(m, P), c.reshape(m, P, 3)


class VolumeField(nn.Module):
    """z → Linear → (C_0, D/2^n, H/2^n, W/2^n) → n transposed Conv3d (kernel 4, stride 2) → (4, D, H, W).

    The grid covers ``volume_extent`` (x, y, z) m centered on the object's NeRF origin. Raw values are
    interpolated first and activated after (σ = scale · softplus(raw + shift), c = sigmoid(raw)), so a
    surface stays sharp inside one voxel; outside the grid σ is 0.
    """

    def __init__(self, cfg: AutoencoderConfig):
        super().__init__()
        n = len(cfg.volume_channels)
        self.base = tuple(s // 2 ** n for s in cfg.volume_grid)
        self.channels = cfg.volume_channels
        self.project = nn.Linear(cfg.latent_dim, cfg.volume_channels[0] * math.prod(self.base))
        layers: list[nn.Module] = []
        widths = [*cfg.volume_channels, 4]
        for i in range(n):
            layers.append(nn.ConvTranspose3d(widths[i], widths[i + 1], 4, stride=2, padding=1))
            if i < n - 1:
                layers.append(nn.LeakyReLU(0.2, inplace=True))
        self.up = nn.Sequential(*layers)
        self.density_scale = cfg.volume_density_scale
        self.density_shift = cfg.volume_density_shift
        self.register_buffer('half_extent', torch.tensor(cfg.volume_extent) / 2, persistent=False)

    def decode(self, z: Tensor) -> Tensor:
        """(m, k) latents → (m, 4, D, H, W) raw volumes (channel 0: density, 1-3: color)."""
        h = F.leaky_relu(self.project(z), 0.2).reshape(len(z), self.channels[0], *self.base)
        return self.up(h)

    def sample(self, volumes: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
        """Trilinear reads of raw volumes (m, 4, D, H, W) at object-frame points x (m, P, 3) →
        σ (m, P), c (m, P, 3)."""
        g = x / self.half_extent                                                  # [-1, 1] inside
        raw = F.grid_sample(volumes, g.unsqueeze(1).unsqueeze(1), mode='bilinear', padding_mode='border',
                            align_corners=False).flatten(2)                       # (m, 4, P)
        inside = (g.abs() <= 1).all(-1)
        sigma = self.density_scale * F.softplus(raw[:, 0] + self.density_shift) * inside
        return sigma, torch.sigmoid(raw[:, 1:].transpose(1, 2))

    def forward(self, x: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """x (m, P, 3) object-frame points, z (m, k) → σ (m, P), c (m, P, 3)."""
        return self.sample(self.decode(z), x)


def object_field(cfg: AutoencoderConfig) -> nn.Module:
    """The configured decoder f."""
    return VolumeField(cfg) if cfg.decoder == 'volume' else ConditionalNeRF(cfg)
