"""Device placement without a GPU: run the model's device-agnostic pieces on the ``meta`` device.

A tensor created on the CPU and mixed with tensors on another device raises on ``meta`` exactly as
it does on CUDA (0-dim CPU tensors are allowed as scalars on both), so these tests catch the bugs
that would break ``train_autoencoder --device cuda``. Data-dependent ops (``nonzero``, ``unique``)
have no meta implementation, so the culled fast path and ``render_view_pixels`` are not covered.
"""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from nerfdyn_model.autoencoder import CompositionalAutoencoder
from nerfdyn_model.encoder import ObjectState, _box_corners
from nerfdyn_model.geometry import inverse_transform_points, pixel_rays, quaternion_to_matrix, ray_box_bounds
from nerfdyn_model.renderer import render_rays, sample_along_rays

META = torch.device('meta')


@pytest.fixture
def meta_model(make_config) -> CompositionalAutoencoder:
    return CompositionalAutoencoder(make_config()).to(META)


@pytest.fixture
def meta_state(meta_model) -> ObjectState:
    k = meta_model.cfg.latent_dim
    return ObjectState(torch.zeros(2, k, device=META), torch.zeros(2, 3, device=META),
                       torch.zeros(2, 2, 3, device=META), torch.tensor([1, 2], device=META))


def test_meta_device_catches_mixed_devices():
    """The premise: mixing a CPU tensor into meta math raises, a 0-dim CPU scalar does not."""
    a = torch.zeros(3, device=META)
    with pytest.raises(RuntimeError):
        torch.maximum(a, torch.zeros(3))
    assert torch.where(a > 0, a, torch.tensor(1.0)).device == META


def test_feature_encoder_and_latents(meta_model, monkeypatch):
    # E runs only where a view sees an object, found with nonzero(): meta tensors have no values, so
    # let the meta nonzero() assume every element is non-zero
    import torch.fx.experimental._config as fx_config

    monkeypatch.setattr(fx_config, 'meta_nonzero_assume_all_nonzero', True)
    enc = meta_model.encoder
    images = torch.zeros(4, 3, 32, 32, device=META)
    labels = torch.zeros(4, 32, 32, dtype=torch.long, device=META)
    proj = torch.zeros(4, 3, 4, device=META)
    samples = enc.E(images, labels, proj, enc.grid_points.reshape(-1, 3))
    z = enc._latents(samples, torch.tensor([1, 2], device=META))
    assert z.device == META and z.shape == (2, meta_model.cfg.latent_dim)


def test_geometry(meta_state):
    P = torch.zeros(3, 4, device=META)
    o, d = pixel_rays(P, torch.zeros(5, 2, device=META))
    n, f, h = ray_box_bounds(o, d, torch.zeros(3, device=META), torch.ones(3, device=META))
    q = torch.zeros(7, device=META)
    pts = inverse_transform_points(torch.zeros(4, 3, device=META), q)
    corners = _box_corners(meta_state.boxes) @ quaternion_to_matrix(q[3:7]).T
    assert {t.device for t in (o, d, n, f, h, pts, corners)} == {META}


@pytest.mark.parametrize('dense', [False, True])
def test_render_rays_with_jitter(meta_model, meta_state, dense):
    cfg = meta_model.cfg
    if not dense:       # the culled path needs nonzero(): evaluate everywhere instead
        cfg = replace(cfg, hull_culling=False)
    out = render_rays(meta_model.nerf, cfg, meta_state, torch.zeros(6, 3, device=META),
                      torch.ones(6, 3, device=META), jitter=True, dense=dense)
    assert out.rgb.device == META and out.rgb.shape == (6, 3)


def test_hull_boxes(meta_model):
    enc = meta_model.encoder
    N = enc.grid_points.reshape(-1, 3).shape[0]
    boxes = enc.hull_boxes(torch.zeros(4, N, dtype=torch.long, device=META), torch.tensor([1, 2], device=META))
    assert boxes.device == META and boxes.shape == (2, 2, 3)


def test_sample_along_rays_without_jitter():
    t, delta = sample_along_rays(torch.zeros(5, device=META), torch.ones(5, device=META), 4, jitter=False)
    assert t.device == META and delta.shape == (5, 4)


@pytest.mark.parametrize(('flags', 'native'), [('fpu avx2 avx512f avx512_bf16', True),
                                               ('fpu avx2 amx_bf16 amx_tile', True), ('fpu avx2 avx512f', False)])
def test_bf16_auto_follows_the_cpu_flags(tmp_path, flags, native):
    from nerfdyn_model.world_model import native_bf16, resolve_bf16

    info = tmp_path / 'cpuinfo'
    info.write_text(f'processor\t: 0\nmodel name\t: test\nflags\t\t: {flags}\n\nprocessor\t: 1\nflags\t\t: {flags}\n')
    assert native_bf16('cpu', str(info)) is native
    assert not native_bf16('cpu', str(tmp_path / 'missing'))
    assert resolve_bf16('on') and not resolve_bf16('off')
    with pytest.raises(ValueError, match='bf16 must be one of'):
        resolve_bf16('yes')
