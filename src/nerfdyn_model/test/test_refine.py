"""Test-time latent refinement: only the chosen latents move, the weights do not, the fit improves."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfdyn_model.autoencoder import CompositionalAutoencoder
from nerfdyn_model.refine import refine_latents
from nerfdyn_model.train_autoencoder import frame_tensors
from nerfdyn_model.world_model import WorldModel
from nerfdyn_perception.masks import load_object_table


def _fit_error(model: CompositionalAutoencoder, state, frame) -> float:
    """Mean squared color error of all the frame's views inside their object masks."""
    _, _, proj, _ = frame_tensors(frame, 'cpu')
    H, W = frame.images.shape[1:3]
    errors = []
    for v in range(len(proj)):
        mask = np.isin(frame.labels[v], frame.object_labels)
        target = frame.images[v].astype(np.float32) / 255.0 * mask[..., None]
        errors.append(((model.render_image(state, proj[v], W, H).numpy() - target) ** 2)[mask])
    return float(np.concatenate(errors).mean())


@pytest.mark.parametrize('decoder', ['mlp', 'volume'])
def test_refinement_lowers_the_fit_error_and_moves_only_the_free_latents(frames, make_config, decoder):
    overrides = {'decoder': 'volume', 'volume_grid': (8, 8, 8), 'volume_channels': (8, 4),
                 'silhouette_weight': 0.1, 'background_rays': 0.1} if decoder == 'volume' \
        else {}
    torch.manual_seed(0)
    model = CompositionalAutoencoder(make_config(**overrides)).eval()
    frame = frames[0]
    images, labels, proj, objs = frame_tensors(frame, 'cpu')
    with torch.no_grad():
        state = model.encode(images, labels, proj, objs)
    weights = {k: v.clone() for k, v in model.state_dict().items()}
    free = torch.ones(len(objs), dtype=torch.bool)
    free[0] = False
    seen = []
    refined = refine_latents(model, frame, state, 60, learning_rate=5e-2, refine=free,
                             on_step=lambda step, _: seen.append(step))
    assert seen == list(range(1, 61))
    assert torch.equal(refined.latents[0], state.latents[0])            # held latent as given
    assert not torch.allclose(refined.latents[1:], state.latents[1:])  # the others moved
    assert torch.equal(refined.centers, state.centers) and torch.equal(refined.boxes, state.boxes)
    assert all(torch.equal(v, weights[k]) for k, v in model.state_dict().items())
    assert all(p.requires_grad for p in model.parameters())             # flags restored
    assert _fit_error(model, refined, frame) < _fit_error(model, state, frame)


def test_zero_steps_return_the_state_unchanged(frames, model):
    images, labels, proj, objs = frame_tensors(frames[0], 'cpu')
    with torch.no_grad():
        state = model.encode(images, labels, proj, objs)
    assert refine_latents(model, frames[0], state, 0) is state


def test_world_model_refines_the_boxes_and_keeps_the_pusher_as_encoded(frames, model):
    frame = frames[0]
    pusher_label = load_object_table().pusher_label
    assert pusher_label in frame.object_labels
    plain = WorldModel(model).encode_frame(frame)
    refined = WorldModel(model, refine_steps=10).encode_frame(frame)
    p = plain.pusher
    assert p == refined.pusher >= 0
    assert torch.equal(refined.latents[p], plain.latents[p])
    boxes = [i for i in range(len(plain.labels)) if i != p]
    assert not torch.allclose(refined.latents[boxes], plain.latents[boxes])
    assert refined.occupancy.shape == plain.occupancy.shape


def test_world_model_rejects_bad_refinement_settings(model):
    with pytest.raises(ValueError, match='refine_steps'):
        WorldModel(model, refine_steps=-1)
    with pytest.raises(ValueError, match='refine_steps'):
        WorldModel(model, refine_learning_rate=0.0)


def test_evaluate_scores_the_refined_encoding(frames, model):
    from nerfdyn_model.evaluate import evaluate_frame

    names = load_object_table().names
    plain = evaluate_frame(model.eval(), frames[0], 'cpu', names)
    refined = evaluate_frame(model, frames[0], 'cpu', names, refine_steps=40, refine_lr=5e-2)
    assert refined['masked_psnr'] > plain['masked_psnr']
    assert np.isfinite(refined['heldout_view_psnr'])


def test_evaluate_cli_writes_the_refined_scores_and_grids(tmp_path, bag, model):
    import json

    from nerfdyn_model.checkpoint import save_checkpoint
    from nerfdyn_model.evaluate import main

    ckpt = save_checkpoint(tmp_path / 'tiny.pt', model)
    out = tmp_path / 'eval'
    assert main(['--data', str(bag), '--out', str(out), '--checkpoint', str(ckpt), '--refine-steps', '3',
                 '--threads', '1', '--quiet']) == 0
    result = json.loads((out / 'evaluation.json').read_text())
    assert result['refine_steps'] == 3 and result['by_num_objects']['2']['frames'] == 1
    assert (out / 'grid_2_objects.png').is_file()
    with pytest.raises(SystemExit):
        main(['--data', str(bag), '--out', str(out), '--checkpoint', str(ckpt), '--refine-steps', '-1'])
