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
        self.fast_path = True                           # False: the plain transposed convolutions everywhere

    def decode(self, z: Tensor, density_only: bool = False) -> Tensor:
        """(m, k) latents → (m, 4, D, H, W) raw volumes (channel 0: density, 1-3: color), or with
        ``density_only`` (m, 1, D, H, W) (occupancy needs nothing else).

        The last layer runs as the equivalent ordinary convolution over its 8 output phases
        (``transposed_conv_by_phases``, channels-last): the same values up to float rounding, 3× faster on
        CPU for this layer without gradients (which costs the most of the decode there) and ~1.8× with
        them (forward + backward). Without gradients (planning, rendering, evaluation) the hidden layers
        run channels-last too (bit-identical, up to 1.6× faster from 16 objects on). The phase weights are
        made from the layer's weights at every call (~0.1 ms; a cache keyed on the tensor's version goes
        stale under fused Adam, which updates in place without bumping it). ``fast_path = False``: plain
        transposed convolutions throughout."""
        h = F.leaky_relu(self.project(z), 0.2).reshape(len(z), self.channels[0], *self.base)
        inference = self.fast_path and not torch.is_grad_enabled()
        if inference:   # the same values; oneDNN's transposed convolutions run faster on it for many objects
            h = h.contiguous(memory_format=torch.channels_last_3d)
        *hidden, last = self.up
        for layer in hidden:
            h = layer(h)
        channels = slice(0, 1) if density_only else slice(None)
        if not self.fast_path:
            return F.conv_transpose3d(h, last.weight[:, channels], last.bias[channels], stride=2, padding=1)
        return transposed_conv_by_phases(h.contiguous(memory_format=torch.channels_last_3d),
                                         phase_weight(last.weight[:, channels]), last.bias[channels])

    def _read(self, volumes: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
        """Raw trilinear reads (m, C, P) of volumes (m, C, D, H, W) at object-frame points x (m, P, 3), and
        which points lie inside the grid (m, P)."""
        g = x / self.half_extent                                                  # [-1, 1] inside
        raw = F.grid_sample(volumes, g.unsqueeze(1).unsqueeze(1), mode='bilinear', padding_mode='border',
                            align_corners=False).flatten(2)
        return raw, (g.abs() <= 1).all(-1)

    def _sigma(self, raw_density: Tensor, inside: Tensor) -> Tensor:
        return self.density_scale * F.softplus(raw_density + self.density_shift) * inside

    def sample(self, volumes: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
        """Trilinear reads of raw volumes (m, 4, D, H, W) at object-frame points x (m, P, 3) →
        σ (m, P), c (m, P, 3)."""
        raw, inside = self._read(volumes, x)
        return self._sigma(raw[:, 0], inside), torch.sigmoid(raw[:, 1:].transpose(1, 2))

    def forward(self, x: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """x (m, P, 3) object-frame points, z (m, k) → σ (m, P), c (m, P, 3)."""
        return self.sample(self.decode(z), x)

    def density(self, x: Tensor, z: Tensor, volumes: Tensor | None = None) -> Tensor:
        """σ (m, P) alone at x (m, P, 3): what ``forward`` gives, without decoding or reading color.
        ``volumes``: z's density volumes (m, 1, D, H, W) from ``decode(z, density_only=True)``, if at hand."""
        raw, inside = self._read(self.decode(z, density_only=True) if volumes is None else volumes, x)
        return self._sigma(raw[:, 0], inside)


# ConvTranspose3d(kernel 4, stride 2, padding 1) writes input voxel i to outputs o = 2i - 1 + t (tap t).
# Output pairs (2q - 1, 2q) read inputs q - 1 and q only: phase 0 (o = 2q - 1) through taps (2, 0), phase 1
# (o = 2q) through taps (3, 1). So the layer is a 2-tap convolution per phase over the input padded by 1,
# its outputs q = 0..n interleaved, and the first and last output cropped.
_PHASE_TAPS = ((2, 0), (3, 1))


def phase_weight(weight: Tensor) -> Tensor:
    """ConvTranspose3d weights (C_in, C_out, 4, 4, 4) → Conv3d weights (8 · C_out, C_in, 2, 2, 2), the
    output channels phase-major (phase z, y, x, then channel)."""
    taps = torch.tensor(_PHASE_TAPS, device=weight.device)                      # (phase, d) → tap
    w = weight[:, :, taps][:, :, :, :, taps][..., taps]           # (C_in, C_out, rz, dz, ry, dy, rx, dx)
    return w.permute(2, 4, 6, 1, 0, 3, 5, 7).reshape(-1, weight.shape[0], 2, 2, 2).contiguous()


def transposed_conv_by_phases(x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
    """``conv_transpose3d(x, w, bias, stride=2, padding=1)`` for a kernel-4 ``w`` given as
    ``phase_weight(w)``: x (n, C_in, D, H, W) → (n, C_out, 2D, 2H, 2W)."""
    y = F.conv3d(x, weight, padding=1)                                         # (n, 8 C_out, D+1, H+1, W+1)
    n, _, D, H, W = y.shape
    c = weight.shape[0] // 8
    y = y.reshape(n, 2, 2, 2, c, D, H, W).permute(0, 4, 5, 1, 6, 2, 7, 3).reshape(n, c, 2 * D, 2 * H, 2 * W)
    return y[:, :, 1:-1, 1:-1, 1:-1] + bias.view(1, -1, 1, 1, 1)


def object_field(cfg: AutoencoderConfig) -> nn.Module:
    """The configured decoder f."""
    return VolumeField(cfg) if cfg.decoder == 'volume' else ConditionalNeRF(cfg)
