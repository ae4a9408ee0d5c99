"""Checkpoints: round trip, clear errors on mismatched configs or shapes, no unpickling of arbitrary objects."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from nerfdyn_model import checkpoint as ckpt
from nerfdyn_model.autoencoder import CompositionalAutoencoder
from nerfdyn_model.checkpoint import CheckpointError, load_checkpoint, save_checkpoint


@pytest.fixture
def saved(tmp_path, model) -> Path:
    return save_checkpoint(tmp_path / 'sub' / 'ae.pt', model, {'step': 12, 'note': 'x'})


def _payload(path: Path) -> dict:
    return torch.load(path, weights_only=True)


def test_round_trip(saved, model, frames, tiny_cfg, make_sample):
    assert saved.is_file() and not saved.with_suffix('.pt.tmp').exists()
    loaded, extra = load_checkpoint(saved)
    assert extra == {'step': 12, 'note': 'x'}
    assert loaded.cfg == model.cfg == tiny_cfg
    a, b = model.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    model.eval()
    loaded.eval()
    sample = make_sample(frames[0], tiny_cfg)
    with torch.no_grad():
        la, ra = model(sample)
        lb, rb = loaded(sample)
        sa = model.encode(sample.images, sample.labels, sample.projections, sample.object_labels)
        sb = loaded.encode(sample.images, sample.labels, sample.projections, sample.object_labels)
    assert torch.equal(la, lb) and torch.equal(ra, rb) and torch.equal(sa.latents, sb.latents)
    # loading with the matching expected config is fine
    load_checkpoint(saved, expect=tiny_cfg)


def test_round_trip_after_training_changes_weights(tmp_path, model, frames, tiny_cfg, make_sample):
    """Saved weights are the trained ones, not the initialisation."""
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    loss, _ = model(make_sample(frames[0], tiny_cfg))
    loss.backward()
    opt.step()
    path = save_checkpoint(tmp_path / 'trained.pt', model)
    loaded, _ = load_checkpoint(path)
    torch.manual_seed(0)
    fresh = CompositionalAutoencoder(tiny_cfg)
    name = 'nerf.color.weight'
    assert torch.equal(loaded.state_dict()[name], model.state_dict()[name])
    assert not torch.equal(loaded.state_dict()[name], fresh.state_dict()[name])


def test_mismatched_config_names_the_shapes(saved, tmp_path):
    payload = _payload(saved)
    payload['config']['latent_dim'] = payload['config']['latent_dim'] + 3
    bad = tmp_path / 'bad_latent.pt'
    torch.save(payload, bad)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(bad)
    msg = str(info.value)
    assert str(bad) in msg and 'shape' in msg
    assert 'Phi.dense' in msg or 'nerf.trunk' in msg, msg      # a weight whose shape depends on latent_dim
    assert '11' in msg, msg                                       # the model's latent_dim 8 + 3


def test_missing_and_unexpected_weights_are_named(saved, tmp_path):
    payload = _payload(saved)
    payload['state_dict']['nerf.extra.weight'] = torch.zeros(2)
    del payload['state_dict']['nerf.sigma.bias']
    bad = tmp_path / 'bad_keys.pt'
    torch.save(payload, bad)
    with pytest.raises(CheckpointError, match=r'nerf\.sigma\.bias') as info:
        load_checkpoint(bad)
    assert 'nerf.extra.weight' in str(info.value)


def test_unknown_config_field(saved, tmp_path):
    payload = _payload(saved)
    payload['config']['warp_drive'] = True
    bad = tmp_path / 'bad_field.pt'
    torch.save(payload, bad)
    with pytest.raises(CheckpointError, match='warp_drive'):
        load_checkpoint(bad)


def test_invalid_config_value(saved, tmp_path):
    payload = _payload(saved)
    payload['config']['nerf_input'] = 'sideways'
    bad = tmp_path / 'bad_value.pt'
    torch.save(payload, bad)
    with pytest.raises(CheckpointError, match='sideways'):
        load_checkpoint(bad)


def test_expect_names_the_differing_fields(saved, make_config):
    other = make_config(latent_dim=16, samples_per_ray=4)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(saved, expect=other)
    msg = str(info.value)
    assert 'latent_dim' in msg and 'samples_per_ray' in msg and '16' in msg
    assert 'feature_dim' not in msg, 'only the differing fields are named'


def test_not_a_checkpoint(tmp_path):
    plain = tmp_path / 'weights.pt'
    torch.save({'weights': torch.zeros(3)}, plain)
    with pytest.raises(CheckpointError, match='not a nerfdyn-autoencoder checkpoint'):
        load_checkpoint(plain)
    tensor = tmp_path / 'tensor.pt'
    torch.save(torch.zeros(3), tensor)
    with pytest.raises(CheckpointError, match='not a nerfdyn-autoencoder checkpoint'):
        load_checkpoint(tensor)
    with pytest.raises(CheckpointError, match='no such checkpoint'):
        load_checkpoint(tmp_path / 'missing.pt')


def test_wrong_version(saved, tmp_path):
    payload = _payload(saved)
    payload['version'] = 99
    bad = tmp_path / 'v99.pt'
    torch.save(payload, bad)
    with pytest.raises(CheckpointError, match='version 99'):
        load_checkpoint(bad)


@pytest.mark.parametrize('corruption', ['text', 'truncated', 'flipped', 'empty'])
def test_corrupt_file(saved, tmp_path, corruption):
    data = saved.read_bytes()
    bad = tmp_path / f'{corruption}.pt'
    if corruption == 'text':
        bad.write_text('this is not a checkpoint\n')
    elif corruption == 'truncated':
        bad.write_bytes(data[:len(data) // 2])
    elif corruption == 'flipped':
        bad.write_bytes(data[:64] + bytes(b ^ 0xFF for b in data[64:4096]) + data[4096:])
    else:
        bad.write_bytes(b'')
    with pytest.raises(CheckpointError, match='not a loadable checkpoint') as info:
        load_checkpoint(bad)
    assert str(bad) in str(info.value)


class _Exploit:
    """Unpickling this calls ``os.mkdir(marker)``: what ``torch.load(weights_only=False)`` would do."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return os.mkdir, (self.marker,)


def test_arbitrary_objects_are_not_unpickled(saved, tmp_path):
    payload = _payload(saved)
    marker = tmp_path / 'pwned'
    payload['extra'] = {'hook': _Exploit(marker)}
    evil = tmp_path / 'evil.pt'
    torch.save(payload, evil)
    with pytest.raises(CheckpointError, match='not a loadable checkpoint'):
        load_checkpoint(evil)
    assert not marker.exists(), 'loading a checkpoint executed code from it'
    # the payload is live: an unsafe load would have run it (so the check above can fail)
    torch.load(evil, weights_only=False)
    assert marker.is_dir()


def test_load_uses_weights_only(saved, monkeypatch):
    calls = []
    real = torch.load

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(ckpt.torch, 'load', spy)
    load_checkpoint(saved)
    assert calls and all(c.get('weights_only') is True for c in calls)


def test_default_checkpoint_error_names_where_it_looked(monkeypatch, tmp_path):
    monkeypatch.setattr(ckpt, 'PACKAGE_MODELS', tmp_path / 'models')
    try:
        found = ckpt.default_checkpoint()
    except CheckpointError as exc:
        assert str(tmp_path / 'models' / 'default' / 'autoencoder.pt') in str(exc)
    else:                                       # an installed copy in the package share directory
        assert found.is_file() and found.name == 'autoencoder.pt'


@pytest.mark.parametrize('damage', ['no_config', 'no_state_dict', 'weight_not_a_tensor'])
def test_incomplete_payload(saved, tmp_path, damage):
    payload = _payload(saved)
    if damage == 'no_config':
        del payload['config']
    elif damage == 'no_state_dict':
        del payload['state_dict']
    else:
        payload['state_dict']['nerf.sigma.bias'] = 3
    bad = tmp_path / f'{damage}.pt'
    torch.save(payload, bad)
    with pytest.raises(CheckpointError):
        load_checkpoint(bad)


def test_inconsistent_config_lengths(saved, tmp_path):
    payload = _payload(saved)
    payload['config']['phi_channels'] = [4, 8]
    bad = tmp_path / 'phi.pt'
    torch.save(payload, bad)
    with pytest.raises(CheckpointError, match='phi_channels'):
        load_checkpoint(bad)


def test_shipped_autoencoder_is_the_named_cpu_config():
    """The shipped weights carry the config `--config cpu` trains, field for field (no hidden overrides)."""
    from nerfdyn_model.config import named_config

    load_checkpoint(ckpt.default_checkpoint(), expect=named_config('cpu'))   # CheckpointError lists any difference


def test_weights_digest_follows_the_weights_not_the_file(saved, tmp_path, model):
    """Same weights in another file (another extra) share the digest; one changed value changes it."""
    from nerfdyn_model.checkpoint import weights_digest

    other = save_checkpoint(tmp_path / 'copy.pt', model, {'renamed': True})
    a, _ = load_checkpoint(saved)
    b, _ = load_checkpoint(other)
    assert saved.read_bytes() != other.read_bytes()
    assert weights_digest(a) == weights_digest(b) == weights_digest(model)
    with torch.no_grad():
        b.nerf.color.weight.view(-1)[0] += 1e-6
    assert weights_digest(b) != weights_digest(a)


def test_pairing_mismatch_names_both_digests(model):
    from nerfdyn_model.checkpoint import pairing_mismatch, weights_digest

    assert pairing_mismatch(model, {}) is None                                        # older files: no record
    assert pairing_mismatch(model, {'autoencoder_weights_sha256': weights_digest(model)}) is None
    why = pairing_mismatch(model, {'autoencoder_weights_sha256': '0123456789abcdef'})
    assert why is not None and '0123456789abcdef' in why and weights_digest(model) in why


def test_shipped_dynamics_belong_to_the_shipped_autoencoder():
    """The shipped dynamics files record the shipped autoencoder's weights (no false 'another autoencoder')."""
    from nerfdyn_model.checkpoint import load_dynamics, pairing_mismatch

    ae, _ = load_checkpoint(ckpt.default_checkpoint(), bf16=False)
    for variant in ('full', 'dense'):
        _, extra = load_dynamics(ckpt.default_dynamics_checkpoint(variant))
        assert 'autoencoder_weights_sha256' in extra, variant
        assert pairing_mismatch(ae, extra) is None, variant


def test_grow_adds_image_features_and_keeps_the_function(saved, model, frames, tiny_cfg, make_sample):
    """``grow``: a checkpoint loads into a config with the per-view CNN; the new head columns start at 0, so
    the latents and the loss are the checkpoint's; without ``grow`` the new weights are an error."""
    with pytest.raises(CheckpointError, match='do not match'):
        load_checkpoint(saved, image_features=8)
    grown, _ = load_checkpoint(saved, grow=True, image_features=8)
    assert grown.cfg.image_features == 8 and grown.encoder.E.cnn is not None
    head = grown.encoder.E.head[0].weight
    old = 3 + tiny_cfg.coord_features
    assert torch.equal(head[:, :old], model.encoder.E.head[0].weight) and (head[:, old:] == 0).all()
    model.eval()
    grown.eval()
    sample = make_sample(frames[0], tiny_cfg)
    with torch.no_grad():
        a = model.encode(sample.images, sample.labels, sample.projections, sample.object_labels)
        b = grown.encode(sample.images, sample.labels, sample.projections, sample.object_labels)
    torch.testing.assert_close(a.latents, b.latents, rtol=1e-5, atol=1e-6)
    # shrinking is not growing: a checkpoint with the CNN does not load into one without it
    bigger = save_checkpoint(saved.with_name('grown.pt'), grown)
    with pytest.raises(CheckpointError, match='unexpected'):
        load_checkpoint(bigger, grow=True, image_features=0)
