"""benchmarks/model/episode_trace.py on a tiny recorded episode: the table it prints is the rollout evaluate scores."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import numpy as np
import pytest

from nerfdyn_model.checkpoint import save_checkpoint, save_dynamics
from nerfdyn_model.data import scene_frames
from nerfdyn_model.dynamics import DynamicsConfig, PropagationNetwork
from nerfdyn_model.rollout_eval import rollout_episode
from nerfdyn_model.world_model import WorldModel
from nerfdyn_perception.masks import Masker, load_object_table

SCRIPT = Path(__file__).resolve().parents[3] / 'benchmarks' / 'model' / 'episode_trace.py'


def _main():
    """The script's ``main`` (a benchmark script, not a module of the package)."""
    return runpy.run_path(str(SCRIPT))['main']


def test_trace_rows_are_the_simulators_and_the_models_centers(tmp_path, bag, model):
    ae_path = save_checkpoint(tmp_path / 'ae.pt', model)
    net = PropagationNetwork(DynamicsConfig(latent_dim=model.cfg.latent_dim))
    dyn_path = save_dynamics(tmp_path / 'dyn.pt', net)
    out = tmp_path / 'trace.json'
    trace = _main()
    assert trace(['--data', str(bag), '--autoencoder', str(ae_path), '--dynamics', str(dyn_path),
                  '--steps', '2', '--json', str(out)]) == 0
    episodes = json.loads(out.read_text())['episodes']
    assert len(episodes) == 1 and len(episodes[0]['steps']) == 3

    masker = Masker(load_object_table())
    frames = scene_frames(bag, model.cfg, masker)
    ro = rollout_episode(WorldModel(model.eval(), net), frames, masker.table.pusher_label, 2, image_every=10 ** 9)
    assert episodes[0]['error_cm'] == pytest.approx(ro.com_error_cm[2], abs=1e-3)
    for t, rows in enumerate(episodes[0]['steps']):
        assert len(rows) == len(frames[0].object_labels)
        for i, k in enumerate(frames[0].object_labels):
            row = rows[masker.table.names[k - 1]]
            true = frames[t].gt_centers[frames[t].object_labels.index(k)][:2] * 100
            assert row['true_cm'] == pytest.approx(true, abs=0.01)
            start = frames[0].gt_centers[i][:2] * 100
            assert row['true_motion_cm'] == pytest.approx(np.linalg.norm(true - start), abs=0.01)
            assert row['model_cm'] == pytest.approx(ro.states[t].com.numpy()[i][:2] * 100, abs=0.01)
            assert row['error_cm'] == pytest.approx(np.linalg.norm(np.subtract(row['model_cm'], row['true_cm'])),
                                                    abs=0.02)

    # an error floor no episode reaches: nothing traced, still exit 0
    assert trace(['--data', str(bag), '--autoencoder', str(ae_path), '--dynamics', str(dyn_path),
                  '--steps', '2', '--min-error', '1e6', '--json', str(out)]) == 0
    assert json.loads(out.read_text())['episodes'] == []


def test_a_corrupt_checkpoint_is_a_clear_error(tmp_path, bag, capsys):
    bad = tmp_path / 'bad.pt'
    bad.write_bytes(b'not a checkpoint')
    assert _main()(['--data', str(bag), '--autoencoder', str(bad), '--steps', '2']) == 2
    assert 'episode_trace:' in capsys.readouterr().err
