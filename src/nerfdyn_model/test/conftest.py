"""Shared fixtures for the model tests: a tiny config, a tiny datagen bag and its frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from nerfdyn_model.autoencoder import CompositionalAutoencoder, TrainingSample
from nerfdyn_model.config import AutoencoderConfig, named_config
from nerfdyn_model.data import SceneFrame, load_scene_frames, training_sample

# Small enough that a training step takes a few ms on one core.
TINY = dict(image_size=(32, 32), grid=(4, 8, 8), phi_channels=(4, 8, 8), phi_dense=(32,), nerf_hidden=(32, 32),
            encoder_hidden=(16,), feature_dim=8, latent_dim=8, coord_features=8, nerf_lift=16,
            samples_per_ray=8, rays_per_step=64)


def tiny_config(**overrides) -> AutoencoderConfig:
    """The ``cpu_mlp`` config (the MLP decoder) shrunk to test size (``overrides`` on top; decoder='volume' etc.)."""
    return named_config('cpu_mlp', **{**TINY, **overrides})


@pytest.fixture(autouse=True)
def _one_thread():
    """Tests share 2 cores with other work: keep torch on one thread and restore afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope='session')
def bag_root(tmp_path_factory) -> Path:
    """A datagen set: one 32 × 32 episode, 2 boxes + pusher, a few frames (``bag_root/episode_00000``)."""
    from nerfdyn_sim.datagen import DatagenConfig, generate

    root = tmp_path_factory.mktemp('bags32')
    generate(DatagenConfig(out=str(root), num_objects=2, episodes=1, seed=1, width=32, height=32, max_steps=4),
             progress=False)
    return root


@pytest.fixture(scope='session')
def bag(bag_root) -> Path:
    return bag_root / 'episode_00000'


@pytest.fixture(scope='session')
def tiny_cfg() -> AutoencoderConfig:
    return tiny_config()


@pytest.fixture(scope='session')
def frames(bag, tiny_cfg) -> list[SceneFrame]:
    out = load_scene_frames([bag], tiny_cfg, progress=False)
    assert len(out) >= 2 and all(len(f.object_labels) >= 2 for f in out)
    return out


@pytest.fixture
def model(tiny_cfg) -> CompositionalAutoencoder:
    torch.manual_seed(0)
    return CompositionalAutoencoder(tiny_cfg)


def _make_sample(frame: SceneFrame, cfg: AutoencoderConfig, seed: int = 0) -> TrainingSample:
    return training_sample(frame, cfg, np.random.default_rng(seed))


@pytest.fixture(scope='session')
def make_config():
    """``make_config(**overrides)`` → the tiny config with overrides (test files cannot import conftest)."""
    return tiny_config


@pytest.fixture(scope='session')
def make_sample():
    """``make_sample(frame, cfg, seed=0)`` → a TrainingSample drawn with a fixed seed."""
    return _make_sample
