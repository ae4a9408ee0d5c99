"""Test-time latent refinement: the encoder's latents polished against the views they came from.

Ω finds each object's latent z_j in one pass; the decoder can draw the scene better than from that z
(``benchmarks/model/latent_refinement.py`` measures the gap). Refinement keeps every weight frozen and
takes a few Adam steps on the chosen objects' z_j alone, on the loss the autoencoder was trained with
(photometric, plus its silhouette term and background rays when the config has them), over rays of all
the observed views. Centers and boxes come from the masks and do not change.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import torch
from torch import Tensor, nn

from nerfdyn_model.autoencoder import CompositionalAutoencoder, state_loss
from nerfdyn_model.data import SceneFrame, training_sample
from nerfdyn_model.encoder import ObjectState


@contextmanager
def frozen(module: nn.Module):
    """The module's weights out of autograd for the block (no gradient is computed for them)."""
    flags = [p.requires_grad for p in module.parameters()]
    for p in module.parameters():
        p.requires_grad_(False)
    try:
        yield module
    finally:
        for p, flag in zip(module.parameters(), flags, strict=True):
            p.requires_grad_(flag)


def refine_latents(model: CompositionalAutoencoder, frame: SceneFrame, state: ObjectState, steps: int, *,
                   learning_rate: float = 1e-2, seed: int = 0, refine: Tensor | None = None,
                   photometric_only: bool = False,
                   on_step: Callable[[int, ObjectState], None] | None = None) -> ObjectState:
    """``state`` (the encoding of ``frame``) with its latents optimised for ``steps`` Adam steps.

    Args:
        refine: (m,) bool, the objects whose latents may change (default: all).
        photometric_only: the color loss alone, on rays inside the masks (no silhouette, no background).
        on_step: called after every step with the step count and the current state (latents detached).

    Returns the refined :class:`ObjectState` (latents (m, k), detached; the rest as given).
    """
    if steps <= 0:
        return state
    cfg = replace(model.cfg, holdout_view_probability=0.0, target_views_per_step=frame.images.shape[0])
    if photometric_only:
        cfg = replace(cfg, silhouette_weight=0.0, background_rays=0.0)
    keep = torch.ones(len(state.latents), dtype=torch.bool) if refine is None else refine.to(torch.bool).cpu()
    device = state.latents.device
    keep = keep.to(device)
    free = state.latents[keep].detach().clone().requires_grad_(True)
    optimizer = torch.optim.Adam([free], lr=learning_rate)
    rng = np.random.default_rng(seed)
    was_training = model.training
    model.eval()

    def current() -> Tensor:
        z = state.latents.detach().clone()
        z[keep] = free
        return z

    try:
        with frozen(model), torch.enable_grad():
            for step in range(1, steps + 1):
                sample = training_sample(frame, cfg, rng).to(device)
                if not len(sample.pixels):
                    break
                st = ObjectState(current(), state.centers, state.boxes, state.labels)
                loss = state_loss(model, st, sample, cfg.silhouette_weight)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                if on_step is not None:
                    on_step(step, ObjectState(current().detach(), state.centers, state.boxes, state.labels))
    finally:
        model.train(was_training)
    return ObjectState(current().detach(), state.centers, state.boxes, state.labels)
