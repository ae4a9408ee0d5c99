"""The compositional autoencoder: shapes, gradients reach the encoder, fast path = plain path, training learns."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfdyn_model.autoencoder import CompositionalAutoencoder, psnr
from nerfdyn_model.config import CONFIGS, AutoencoderConfig, named_config
from nerfdyn_model.data import training_sample


def _encode(model: CompositionalAutoencoder, sample):
    return model.encode(sample.images, sample.labels, sample.projections, sample.object_labels)


# ---------------------------------------------------------------------- configs and shapes
def test_named_configs_construct():
    assert set(CONFIGS) == {'paper', 'cpu', 'cpu_mlp'}
    cpu = named_config('cpu')
    assert (cpu.decoder, cpu.phi_input, cpu.silhouette_weight) == ('volume', 'object_centered', 0.1)
    assert cpu.phi_extent == (0.16, 0.16, 0.1)
    assert named_config('cpu_mlp').decoder == 'mlp'
    paper = named_config('paper')
    assert (paper.name, paper.feature_dim, paper.latent_dim, paper.phi_channels) == ('paper', 64, 64, (128, 128, 128))
    assert paper.nerf_input == 'absolute' and paper.nerf_hidden == (300, 300, 300)
    for name in CONFIGS:
        cfg = named_config(name)
        model = CompositionalAutoencoder(cfg)
        assert sum(p.numel() for p in model.parameters()) > 0
        assert AutoencoderConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match='unknown config'):
        named_config('gpu')
    with pytest.raises(ValueError, match='nerf_input'):
        named_config('cpu', nerf_input='relative')
    with pytest.raises(ValueError, match='grid'):
        named_config('cpu', grid=(2, 8, 8))


def test_paper_config_renders_a_few_rays(frames):
    """One tiny forward pass at the paper's sizes (few rays, 32 × 32 input): the big shapes fit together."""
    cfg = named_config('paper', image_size=(32, 32), rays_per_step=16, samples_per_ray=4)
    torch.manual_seed(0)
    model = CompositionalAutoencoder(cfg).eval()
    with torch.no_grad():
        loss, rgb = model(training_sample(frames[0], cfg, np.random.default_rng(0)))
    assert rgb.shape == (16, 3) and torch.isfinite(loss)


def test_shapes(model, frames, tiny_cfg, make_sample):
    model.eval()
    sample = make_sample(frames[0], tiny_cfg)
    m, k = len(frames[0].object_labels), tiny_cfg.latent_dim
    state = _encode(model, sample)
    assert state.latents.shape == (m, k) and state.centers.shape == (m, 3) and state.boxes.shape == (m, 2, 3)
    assert state.labels.tolist() == frames[0].object_labels
    lo, hi = torch.tensor(tiny_cfg.workspace_min), torch.tensor(tiny_cfg.workspace_max)
    assert (state.boxes[:, 0] <= state.boxes[:, 1]).all()
    assert (state.boxes >= lo - 1e-6).all() and (state.boxes <= hi + 1e-6).all()
    torch.testing.assert_close(state.centers, state.boxes.mean(dim=1))

    out = model.render_pixels(state, sample.projections[0], sample.pixels[:50])
    assert out.rgb.shape == (50, 3) and out.opacity.shape == (50,) and out.depth.shape == (50,)
    rgb, opacity = out.rgb.detach(), out.opacity.detach()
    assert float(rgb.min()) >= 0.0 and float(rgb.max()) <= 1.0
    assert float(opacity.min()) >= 0.0 and float(opacity.max()) <= 1.0 + 1e-6

    D, H, W = tiny_cfg.grid
    occ = model.occupancy(state)
    assert occ.shape == (m, D, H, W) and occ.dtype == torch.bool
    assert model.densities(state, torch.zeros(7, 3)).shape == (m, 7)
    assert model.centers_of_mass(state).shape == (m, 3)
    image = model.render_image(state, sample.projections[1], 12, 10, chunk=37)
    assert image.shape == (10, 12, 3)

    loss, rgb = model(sample)
    assert loss.ndim == 0 and rgb.shape == (tiny_cfg.rays_per_step, 3)
    torch.testing.assert_close(loss, ((rgb - sample.target_rgb) ** 2).mean())
    assert psnr(0.01) == pytest.approx(20.0) and psnr(0.0) == float('inf')


def test_hull_culling_zeroes_density_outside_the_boxes(model, frames, tiny_cfg, make_sample):
    model.eval()
    state = _encode(model, make_sample(frames[0], tiny_cfg))
    pts = torch.rand(500, 3) * (torch.tensor(tiny_cfg.workspace_max) - torch.tensor(tiny_cfg.workspace_min)) \
        + torch.tensor(tiny_cfg.workspace_min)
    sigma = model.densities(state, pts)
    inside = ((pts >= state.boxes[:, None, 0]) & (pts <= state.boxes[:, None, 1])).all(-1)
    assert inside.any() and (~inside).any()
    assert (sigma[~inside] == 0).all() and (sigma[inside] > 0).all()    # softplus > 0 inside


# ---------------------------------------------------------------------- gradients
@pytest.mark.parametrize('nerf_input, phi_input, image_features', [
    ('object_relative', 'workspace', 0), ('absolute', 'workspace', 0), ('object_relative', 'object_centered', 0),
    ('object_relative', 'object_centered', 8)])
def test_gradients_reach_the_encoder(frames, make_config, make_sample, nerf_input, phi_input, image_features):
    cfg = make_config(nerf_input=nerf_input, mask_channel=nerf_input == 'object_relative', phi_input=phi_input,
                      image_features=image_features)
    torch.manual_seed(0)
    model = CompositionalAutoencoder(cfg).train()
    loss, _ = model(make_sample(frames[0], cfg))
    loss.backward()
    assert (model.encoder.E.cnn is not None) == (image_features > 0)
    cnn = (model.encoder.E.cnn,) if image_features else ()
    for part in (*cnn, model.encoder.E.coord, model.encoder.E.head, model.encoder.Phi.convs,
                 model.encoder.Phi.dense, model.nerf.lift, model.nerf.trunk, model.nerf.sigma, model.nerf.color):
        for name, p in part.named_parameters():
            assert p.grad is not None, name
            assert torch.isfinite(p.grad).all(), name
            assert p.grad.abs().sum() > 0, f'zero gradient for {name} in {type(part).__name__}'


# ---------------------------------------------------------------------- fast path = plain path
@pytest.mark.parametrize('decoder, nerf_input', [('mlp', 'object_relative'), ('mlp', 'absolute'),
                                                 ('volume', 'object_relative')])
def test_fast_path_equals_plain_path(frames, make_config, make_sample, decoder, nerf_input):
    cfg = make_config(hull_culling=True, bf16=False, nerf_input=nerf_input, rays_per_step=256, decoder=decoder,
                      silhouette_weight=0.1 if decoder == 'volume' else 0.0)
    torch.manual_seed(0)
    model = CompositionalAutoencoder(cfg).eval()                 # eval: no jitter, same samples on both paths
    sample = make_sample(frames[1], cfg, seed=3)
    with torch.no_grad():
        sigma = model.densities(_encode(model, sample), model.encoder.grid_points.reshape(-1, 3))
    assert 0 < int((sigma > 0).sum()) < sigma.numel(), 'the test needs culled and kept points'

    results = []
    for dense in (False, True):
        model.zero_grad(set_to_none=True)
        loss, rgb = model(sample, dense=dense)
        loss.backward()
        results.append((loss.detach(), rgb.detach(), {n: p.grad.clone() for n, p in model.named_parameters()}))
    (l_fast, rgb_fast, g_fast), (l_plain, rgb_plain, g_plain) = results
    torch.testing.assert_close(l_fast, l_plain, rtol=1e-5, atol=0)
    torch.testing.assert_close(rgb_fast, rgb_plain, rtol=1e-5, atol=1e-6)
    assert g_fast.keys() == g_plain.keys()
    for name in g_fast:
        torch.testing.assert_close(g_fast[name], g_plain[name], rtol=1e-4, atol=1e-7, msg=name)
    assert any(g.abs().sum() > 0 for g in g_fast.values())


@pytest.mark.parametrize('image_features', [0, 8])
def test_encoder_features_only_where_objects_are_seen(frames, make_config, make_sample, image_features):
    """E runs only on the (view, point) pairs whose label is an object: y_j, the latents and every
    gradient equal those of E evaluated at every pair (whose extra values the masks zero out), with and
    without CNN features."""
    from nerfdyn_model.encoder import object_features

    cfg = make_config(image_features=image_features)
    torch.manual_seed(0)
    model = CompositionalAutoencoder(cfg)
    enc, sample = model.encoder, make_sample(frames[1], cfg, seed=2)
    points = enc.grid_points.reshape(-1, 3)
    results = []
    for every_pair in (False, True):
        model.zero_grad(set_to_none=True)
        samples = enc.E(sample.images, sample.labels, sample.projections, points, every_pair=every_pair)
        y, _ = object_features(samples, sample.object_labels)
        z = enc.Phi(enc.volumes(samples, sample.object_labels))
        (z ** 2).sum().backward()
        results.append((samples, y.detach(), z.detach(), {n: p.grad.clone() for n, p in enc.E.named_parameters()}))
    (fast, y_fast, z_fast, g_fast), (plain, y_plain, z_plain, g_plain) = results
    seen = plain.labels > 0
    assert 0 < int(seen.sum()) < seen.numel(), 'the test needs pairs with and without an object'
    assert (fast.features[~seen] == 0).all() and (plain.features[~seen] != 0).any()
    torch.testing.assert_close(fast.features[seen], plain.features[seen], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(y_fast, y_plain, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(z_fast, z_plain, rtol=1e-5, atol=1e-6)
    for name in g_plain:
        torch.testing.assert_close(g_fast[name], g_plain[name], rtol=1e-4, atol=1e-6, msg=name)


@pytest.mark.parametrize('image_features', [0, 8])
def test_pooled_features_on_each_objects_grid_match_the_dense_path(frames, make_config, make_sample,
                                                                   image_features):
    """Object-centered Φ input from ``FeatureEncoder.pooled`` (E on the seen pairs, an index_add per
    point) equals y_j of E evaluated at every (view, point) of the object's own grid, masked and averaged
    over the views: the latents and E's and Φ's gradients (with the per-view CNN too)."""
    from nerfdyn_model.encoder import object_features

    cfg = make_config(phi_input='object_centered', phi_extent=(0.16, 0.16, 0.1), image_features=image_features)
    torch.manual_seed(0)
    enc = CompositionalAutoencoder(cfg).encoder
    sample = make_sample(frames[1], cfg, seed=2)
    images, labels, proj, objects = sample.images, sample.labels, sample.projections, sample.object_labels
    results = []
    for pooled in (True, False):
        enc.zero_grad(set_to_none=True)
        if pooled:
            state, _ = enc.encode_with_volumes(images, labels, proj, objects)
            z = state.latents
        else:
            centers = enc.encode_with_volumes(images, labels, proj, objects)[0].centers.detach()
            points = enc.phi_points(centers)
            vols = [enc._phi_input(*object_features(enc.E(images, labels, proj, points[j], every_pair=True),
                                                    objects[j:j + 1])) for j in range(len(objects))]
            z = enc.Phi(torch.cat(vols))
        (z ** 2).sum().backward()
        results.append((z.detach(), {n: p.grad.clone() for n, p in enc.named_parameters()}))
    (z_fast, g_fast), (z_plain, g_plain) = results
    torch.testing.assert_close(z_fast, z_plain, rtol=1e-5, atol=1e-6)
    assert g_fast.keys() == g_plain.keys()
    for name in g_plain:
        torch.testing.assert_close(g_fast[name], g_plain[name], rtol=1e-4, atol=1e-6, msg=name)
    assert all(g.abs().sum() > 0 for n, g in g_fast.items() if n.startswith('E.')), 'E is trained through y_j'


def test_bf16_gives_the_fp32_loss_and_keeps_the_geometry(frames, make_config, make_sample):
    """bf16 autocast covers the MLPs and convolutions only: the hull boxes (from projections and labels)
    are bit-identical, the loss and latents agree to bf16 precision."""
    torch.manual_seed(0)
    fp32 = CompositionalAutoencoder(make_config(bf16=False)).eval()
    bf16 = CompositionalAutoencoder(make_config(bf16=True)).eval()
    bf16.load_state_dict(fp32.state_dict())
    sample = make_sample(frames[0], fp32.cfg, seed=1)
    with torch.no_grad():
        a, b = _encode(fp32, sample), _encode(bf16, sample)
        loss_a, _ = fp32(sample)
        loss_b, _ = bf16(sample)
    assert torch.equal(a.boxes, b.boxes) and b.latents.dtype == torch.float32
    torch.testing.assert_close(b.latents, a.latents, rtol=0.05, atol=0.02 * float(a.latents.abs().max()))
    assert abs(float(loss_b) - float(loss_a)) < 0.02 * float(loss_a)


def test_several_scenes_per_step_average_over_all_their_rays(frames, make_config, make_sample):
    """A list of samples is one forward: the loss is the mean over every ray of every scene."""
    cfg = make_config(scenes_per_step=2)
    torch.manual_seed(0)
    model = CompositionalAutoencoder(cfg).eval()
    a, b = make_sample(frames[0], cfg, seed=1), make_sample(frames[1], cfg, seed=2)
    with torch.no_grad():
        loss, rgb = model([a, b])
        la, ra = model(a)
        lb, rb = model(b)
    torch.testing.assert_close(rgb, torch.cat([ra, rb]))
    n_a, n_b = len(a.pixels), len(b.pixels)
    torch.testing.assert_close(loss, (la * n_a + lb * n_b) / (n_a + n_b))
    with pytest.raises(ValueError, match='scenes_per_step'):
        make_config(scenes_per_step=0)


def test_without_culling_the_boxes_do_not_matter(frames, make_config, make_sample):
    """``hull_culling=False`` (the paper): densities are the NeRF's everywhere, dense or not."""
    cfg = make_config(hull_culling=False)
    torch.manual_seed(0)
    model = CompositionalAutoencoder(cfg).eval()
    sample = make_sample(frames[0], cfg)
    with torch.no_grad():
        a, _ = model(sample)
        b, _ = model(sample, dense=True)
        state = _encode(model, sample)
        sigma = model.densities(state, model.encoder.grid_points.reshape(-1, 3))
    torch.testing.assert_close(a, b)
    assert (sigma > 0).all()


# ---------------------------------------------------------------------- training
def test_tiny_training_run_lowers_the_loss(frames, make_config):
    """80 Adam steps on two frames (fixed seeds): the last 10 losses average < 0.7 × the first 10.

    Over seeds 0-3 this ratio measured 0.39-0.54 (0.51-0.72 at 60 steps, hence 80)."""
    cfg = make_config(nerf_hidden=(64, 64), rays_per_step=256, target_views_per_step=4, holdout_view_probability=0.0)
    torch.manual_seed(0)
    model = CompositionalAutoencoder(cfg).train()
    opt = torch.optim.Adam(model.parameters(), lr=5e-3)
    rng = np.random.default_rng(0)
    losses = []
    for step in range(80):
        loss, _ = model(training_sample(frames[step % 2], cfg, rng))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    first, last = np.mean(losses[:10]), np.mean(losses[-10:])
    assert np.isfinite(losses).all()
    assert last < 0.7 * first, f'loss {first:.4f} -> {last:.4f}'
