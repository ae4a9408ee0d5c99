"""The object field's decoders (MLP with input or FiLM conditioning, voxel volume) and the silhouette loss."""

from __future__ import annotations

import json

import pytest
import torch

from nerfdyn_model.autoencoder import CompositionalAutoencoder, silhouette_loss
from nerfdyn_model.encoder import ObjectState
from nerfdyn_model.field import ConditionalNeRF, VolumeField
from nerfdyn_model.renderer import render_rays

VOLUME = dict(decoder='volume', volume_channels=(8, 4), volume_grid=(8, 8, 8))


def _state(m: int, k: int, centers: torch.Tensor | None = None, half: float = 0.06) -> ObjectState:
    torch.manual_seed(1)
    centers = torch.tensor([[0.05, -0.03, 0.025], [-0.06, 0.04, 0.025], [0.0, 0.1, 0.04]])[:m] \
        if centers is None else centers
    boxes = torch.stack([centers - half, centers + half], dim=1)
    return ObjectState(torch.randn(m, k), centers, boxes, torch.arange(1, m + 1))


def test_config_rejects_bad_decoder_fields(make_config):
    with pytest.raises(ValueError, match='decoder'):
        make_config(decoder='grid')
    with pytest.raises(ValueError, match='nerf_conditioning'):
        make_config(nerf_conditioning='hyper')
    with pytest.raises(ValueError, match='multiples'):
        make_config(**{**VOLUME, 'volume_grid': (6, 8, 8)})
    with pytest.raises(ValueError, match='object_relative'):
        make_config(**VOLUME, nerf_input='absolute')


def test_film_shapes_and_start_from_the_unmodulated_network(make_config):
    cfg = make_config(nerf_conditioning='film')
    nerf = ConditionalNeRF(cfg)
    assert nerf.modulation.out_features == 2 * sum(cfg.nerf_hidden)
    assert nerf.trunk[0].in_features == cfg.nerf_lift, 'z is not concatenated at the input with FiLM'
    x = torch.rand(3, 50, 3) * 0.1
    z = torch.randn(3, cfg.latent_dim)
    sigma, color = nerf(x, z)
    assert sigma.shape == (3, 50) and color.shape == (3, 50, 3)
    # γ = β = 0 at initialisation: every latent gives the same field until training moves them
    torch.testing.assert_close(nerf(x, torch.zeros_like(z))[0], sigma)
    with torch.no_grad():
        nerf.modulation.weight.normal_()
    assert not torch.allclose(nerf(x, z)[0], sigma), 'a trained modulation makes f depend on z'
    with pytest.raises(ValueError, match='grouped'):
        nerf.forward_points(x[:, :2].reshape(-1, 3), z, torch.tensor([0, 1, 2, 0, 1, 2]))


@pytest.mark.parametrize('overrides', [{}, {'nerf_conditioning': 'film'}, VOLUME])
def test_culled_path_equals_dense_path(frames, make_config, make_sample, overrides):
    cfg = make_config(rays_per_step=128, **overrides)
    torch.manual_seed(0)
    model = CompositionalAutoencoder(cfg).eval()
    sample = make_sample(frames[1], cfg, seed=2)
    results = []
    for dense in (False, True):
        model.zero_grad(set_to_none=True)
        loss, rgb = model(sample, dense=dense)
        loss.backward()
        results.append((rgb.detach(), {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}))
    torch.testing.assert_close(results[0][0], results[1][0], rtol=1e-5, atol=1e-6)
    for name, grad in results[0][1].items():
        torch.testing.assert_close(grad, results[1][1][name], rtol=1e-4, atol=1e-7, msg=name)


def test_volume_field_is_continuous_and_differentiable_in_x_and_z(make_config):
    cfg = make_config(**VOLUME)
    torch.manual_seed(0)
    field = VolumeField(cfg).double()
    with torch.no_grad():   # a non-trivial volume: the random init is nearly flat after the shift
        field.density_shift = 0.0
    z = torch.randn(2, cfg.latent_dim, dtype=torch.float64, requires_grad=True)
    x = (torch.rand(2, 40, 3, dtype=torch.float64) - 0.5) * torch.tensor(cfg.volume_extent, dtype=torch.float64) * 0.9
    x.requires_grad_(True)
    sigma, color = field(x, z)
    (sigma.sum() + color.sum()).backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    assert torch.isfinite(z.grad).all() and z.grad.abs().sum() > 0
    # continuity: a 0.1 mm move changes σ by little compared with its range
    with torch.no_grad():
        s0, _ = field(x, z)
        s1, _ = field(x + 1e-4, z)
    assert float((s1 - s0).abs().max()) < 0.05 * float(s0.max() - s0.min() + 1e-9) + 1e-6
    assert torch.autograd.gradcheck(lambda p: field(p, z.detach())[0], (x.detach()[:, :5].clone().requires_grad_(),))


def test_volume_is_zero_outside_its_extent(make_config):
    cfg = make_config(**VOLUME)
    field = VolumeField(cfg)
    far = torch.tensor(cfg.volume_extent) * 0.51
    sigma, _ = field(far.view(1, 1, 3).expand(1, 4, 3).clone(), torch.randn(1, cfg.latent_dim))
    assert torch.equal(sigma, torch.zeros(1, 4))


def test_shifted_object_reads_the_same_volume_at_the_shifted_point(make_config):
    cfg = make_config(**VOLUME, hull_culling=False)
    model = CompositionalAutoencoder(cfg).eval()
    state = _state(2, cfg.latent_dim)
    shift = torch.tensor([0.031, -0.017, 0.0])
    moved = ObjectState(state.latents, state.centers + shift, state.boxes + shift, state.labels)
    pts = state.centers[0] + (torch.rand(300, 3) - 0.5) * 0.1
    torch.testing.assert_close(model.densities(moved, pts + shift), model.densities(state, pts))


def test_occupancy_from_the_volume_is_thresholded_density_on_the_grid(make_config):
    cfg = make_config(**VOLUME)
    model = CompositionalAutoencoder(cfg).eval()
    with torch.no_grad():
        model.nerf.density_shift = 1.0     # some voxels above κ
    state = _state(2, cfg.latent_dim)
    grid = model.encoder.grid_points.reshape(-1, 3)
    volumes = model.nerf.decode(state.latents)
    sigma, _ = model.nerf.sample(volumes, grid.unsqueeze(0) - state.centers.unsqueeze(1))
    inside = ((grid >= state.boxes[:, None, 0]) & (grid <= state.boxes[:, None, 1])).all(-1)
    expected = ((sigma * inside) > cfg.density_threshold).reshape(-1, *cfg.grid)
    occupancy = model.occupancy(state)
    assert torch.equal(occupancy, expected)
    assert 0 < int(occupancy.sum()) < occupancy.numel()


def test_object_opacity_shares_add_up_to_the_opacity(make_config):
    cfg = make_config(hull_culling=True)
    model = CompositionalAutoencoder(cfg).eval()
    state = _state(3, cfg.latent_dim)
    origins = torch.tensor([[0.0, 0.0, 0.5]]).repeat(20, 1)
    target = torch.rand(20, 3) * 0.3 - 0.15
    target[:, 2] = 0.02
    dirs = torch.nn.functional.normalize(target - origins, dim=-1)
    out = render_rays(model.nerf, cfg, state, origins, dirs, object_opacity=True)
    assert out.object_opacity.shape == (3, 20)
    torch.testing.assert_close(out.object_opacity.sum(0), out.opacity, rtol=1e-4, atol=1e-6)


def test_silhouette_loss_is_small_for_matching_masks_and_grows_when_a_box_is_missing():
    labels = torch.tensor([1, 1, 2, 2, 0, 0, 3, 1])
    objects = torch.tensor([1, 2, 3])
    masks = (labels.unsqueeze(0) == objects.unsqueeze(1)).float()             # (3, 8)
    matching = silhouette_loss(masks.clone(), labels, objects)
    assert float(matching) < 1e-3
    missing = masks.clone()
    missing[1] = 0.0                                                          # object 2 not drawn
    assert float(silhouette_loss(missing, labels, objects)) > 100 * float(matching)
    smeared = masks.clone()
    smeared[0, 4:6] = 0.9                                                     # object 1 drawn on background
    assert float(silhouette_loss(smeared, labels, objects)) > 100 * float(matching)


def test_silhouette_and_background_rays_reach_training(frames, make_config, make_sample):
    cfg = make_config(silhouette_weight=0.5, background_rays=0.25, rays_per_step=64)
    sample = make_sample(frames[0], cfg)
    assert sample.target_labels.shape == (64,)
    assert int((sample.target_labels == 0).sum()) >= 16, 'a quarter of the rays lie outside the masks'
    assert torch.equal(sample.target_rgb[sample.target_labels == 0][-16:], torch.zeros(16, 3))
    torch.manual_seed(0)
    model = CompositionalAutoencoder(cfg)
    loss, rgb = model(sample)
    mse = ((rgb - sample.target_rgb) ** 2).mean()
    assert float(loss) > float(mse), 'the silhouette term is added to the photometric loss'
    loss.backward()
    assert model.encoder.Phi.dense[0].weight.grad.abs().sum() > 0


def test_cpu_minutes_snapshots_and_resume_continue_the_curve(bag_root, tmp_path):
    from nerfdyn_model.train_autoencoder import main

    tiny = ['image_size=[32,32]', 'grid=[4,8,8]', 'phi_channels=[4,8,8]', 'phi_dense=[32]', 'encoder_hidden=[16]',
            'feature_dim=8', 'latent_dim=8', 'coord_features=8', 'samples_per_ray=8', 'rays_per_step=64',
            'decoder="volume"', 'volume_channels=[8,4]', 'volume_grid=[8,8,8]']
    out = tmp_path / 'run'
    base = ['--data', str(bag_root), '--out', str(out), '--log-every', '2', '--checkpoint-every', '3',
            '--preview-every', '1000', '--holdout-frames', '1', '--threads', '1', '--quiet']
    assert main([*base, '--cpu-minutes', '0.01', '--snapshots', '0.005', '--set', *tiny]) == 0
    first = json.loads((out / 'metrics.json').read_text())
    assert first['train_cpu_seconds'] > 0.6 and (out / 'snapshot_0.005cpumin.pt').is_file()
    assert main([*base, '--cpu-minutes', '0.02', '--snapshots', '0.005', '0.015', '--resume']) == 0
    second = json.loads((out / 'metrics.json').read_text())
    assert second['step'] > first['step'] and second['train_cpu_seconds'] > 1.2
    cpu = [h['cpu_seconds'] for h in second['history']]
    assert cpu == sorted(cpu) and second['history'][:len(first['history'])] == first['history']
    assert (out / 'snapshot_0.015cpumin.pt').is_file()


@pytest.mark.parametrize('c_in, c_out, shape', [(32, 4, (3, 4, 5)), (8, 1, (1, 2, 3)), (16, 8, (2, 2, 2))])
def test_the_phase_convolution_equals_the_transposed_one(c_in, c_out, shape):
    from nerfdyn_model.field import phase_weight, transposed_conv_by_phases

    torch.manual_seed(c_in)
    w, b, x = torch.randn(c_in, c_out, 4, 4, 4), torch.randn(c_out), torch.randn(2, c_in, *shape)
    expected = torch.nn.functional.conv_transpose3d(x, w, b, stride=2, padding=1)
    torch.testing.assert_close(transposed_conv_by_phases(x, phase_weight(w), b), expected, rtol=1e-4, atol=1e-4)


def test_the_inference_decode_equals_the_training_one_and_follows_new_weights(make_config):
    """Without gradients the last layer runs by phases (and only the density channel for ``density``):
    the same volumes; after a weight update the phase weights are made again."""
    cfg = make_config(**VOLUME)
    torch.manual_seed(0)
    field = VolumeField(cfg)
    z = torch.randn(3, cfg.latent_dim)
    x = (torch.rand(3, 50, 3) - 0.5) * torch.tensor(cfg.volume_extent)
    field.fast_path = False
    trained = field.decode(z).detach()                          # the plain layers
    field.fast_path = True
    with torch.no_grad():
        torch.testing.assert_close(field.decode(z), trained, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(field.decode(z, density_only=True), trained[:, :1], rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(field.density(x, z), field(x, z)[0], rtol=1e-4, atol=1e-5)
        field.up[-1].weight.mul_(2.0)                            # a load, an in-place edit, ...
        again = field.decode(z)
    torch.testing.assert_close(again, field.decode(z).detach(), rtol=1e-4, atol=1e-5)
    assert not torch.allclose(again, trained, atol=1e-3)
    # a fused Adam step (what train_autoencoder takes) updates in place without bumping the tensor's version
    from nerfdyn_model.train_autoencoder import make_optimizer

    optimizer = make_optimizer(field, cfg.learning_rate)
    before = field.decode(z).detach()
    ((field.decode(z) - 1.0) ** 2).mean().backward()
    optimizer.step()
    with torch.no_grad():
        stepped = field.decode(z)
    torch.testing.assert_close(stepped, field.decode(z).detach(), rtol=1e-4, atol=1e-5)
    assert not torch.allclose(stepped, before, atol=1e-6), 'the inference decode follows the optimizer step'


def test_the_training_decode_by_phases_has_the_plain_layers_gradients(make_config):
    """With gradients the last layer runs by phases as well: the volumes and every gradient (latents,
    weights) are those of the plain transposed convolutions."""
    cfg = make_config(**VOLUME)
    torch.manual_seed(0)
    field = VolumeField(cfg)
    z = torch.randn(3, cfg.latent_dim, requires_grad=True)
    target = torch.randn(3, 4, *cfg.volume_grid)
    results = []
    for fast in (True, False):
        field.fast_path = fast
        field.zero_grad(set_to_none=True)
        z.grad = None
        volume = field.decode(z)
        ((volume - target) ** 2).mean().backward()
        results.append((volume.detach(), z.grad.clone(), {n: p.grad.clone() for n, p in field.named_parameters()}))
    (v_fast, z_fast, g_fast), (v_plain, z_plain, g_plain) = results
    torch.testing.assert_close(v_fast, v_plain, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(z_fast, z_plain, rtol=1e-4, atol=1e-7)
    for name in g_plain:
        torch.testing.assert_close(g_fast[name], g_plain[name], rtol=1e-4, atol=1e-7, msg=name)
