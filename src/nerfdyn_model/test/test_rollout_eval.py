"""Open-loop curve summaries: per-step means over episodes of different lengths, their 95 % intervals."""

from __future__ import annotations

import numpy as np

from nerfdyn_model.rollout_eval import plot_curves, summarize_curves, weighted_mean


def _curves(n: int, seed: int = 0) -> list[np.ndarray]:
    """n episodes of 3-21 steps whose error grows with the step, with noise."""
    rng = np.random.default_rng(seed)
    return [np.arange(int(rng.integers(3, 22))) * 0.1 + rng.normal(0, 0.05, 1)[0] for _ in range(n)]


def test_intervals_bracket_the_mean_narrow_with_more_episodes_and_repeat():
    few, many = summarize_curves(_curves(12), 20), summarize_curves(_curves(400), 20)
    again = summarize_curves(_curves(12), 20)
    assert few['ci95'] == again['ci95']                                     # seeded resampling
    for summary in (few, many):
        for t, (mean, band, n) in enumerate(zip(summary['mean'], summary['ci95'], summary['episodes'], strict=True)):
            if n >= 2:
                assert band[0] <= mean <= band[1], t
            else:
                assert band is None, t                                      # no interval from one episode
    width = [b[1] - b[0] for b in (few['ci95'][2], many['ci95'][2])]
    assert width[1] < width[0] / 2                                          # ~1 / sqrt(episodes)


def test_episodes_that_ended_and_nan_steps_do_not_count():
    curves = [np.array([0.0, 1.0, 2.0]), np.array([0.0, 3.0]), np.array([0.0, np.nan, 4.0])]
    s = summarize_curves(curves, 3)
    assert s['episodes'] == [3, 2, 2, 0]
    assert s['mean'][:3] == [0.0, 2.0, 3.0] and s['mean'][3] is None and s['ci95'][3] is None


def test_the_weighted_mean_counts_every_episode_step_once():
    curves = [np.array([0.0, 1.0, 1.0, 1.0]), np.array([0.0, 3.0])]        # the second ends after step 1
    s = summarize_curves(curves, 3)
    assert weighted_mean(s, 1, 3) == (1.0 + 3.0 + 1.0 + 1.0) / 4           # not the mean of the step means (1.33)
    assert weighted_mean(summarize_curves([np.array([0.0])], 3), 1, 3) is None


def test_the_plot_shades_the_intervals(tmp_path):
    summary = {'4': {'full': {'com_error_cm': summarize_curves(_curves(30), 20)},
                     'dense_A': {'com_error_cm': summarize_curves(_curves(30, seed=1), 20)}}}
    plot_curves(summary, 'com_error_cm', 'CoM error (cm)', tmp_path / 'c.png', 'test')
    assert (tmp_path / 'c.png').stat().st_size > 1000


def test_evaluate_writes_intervals_weighted_means_and_every_episodes_curve(tmp_path, bag, model):
    import json

    import torch

    from nerfdyn_model.checkpoint import save_checkpoint, save_dynamics
    from nerfdyn_model.dynamics import DynamicsConfig, PropagationNetwork
    from nerfdyn_model.evaluate import main

    torch.manual_seed(0)
    ae = save_checkpoint(tmp_path / 'ae.pt', model)
    dyn = save_dynamics(tmp_path / 'dyn.pt', PropagationNetwork(DynamicsConfig(latent_dim=model.cfg.latent_dim,
                                                                                hidden=(16, 16), edge_dim=8)))
    out = tmp_path / 'eval'
    assert main(['--data', str(bag), '--out', str(out), '--checkpoint', str(ae), '--dynamics-full', str(dyn),
                 '--rollouts-only', '--variants', 'full', '--max-steps', '3', '--threads', '1', '--quiet']) == 0
    curve = json.loads((out / 'evaluation.json').read_text())['rollouts']['by_num_objects']['2']['full']['com_error_cm']
    assert len(curve['per_episode']) == curve['episodes'][0] == 1
    assert curve['per_episode'][0][:2] == [round(x, 4) for x in curve['mean'][:2]]
    assert curve['ci95'][1] is None                                       # one episode: no interval
    assert curve['weighted_mean_steps_1_20'] is not None
    assert (out / 'com_error.png').is_file()


def test_evaluate_stopped_writes_the_bags_it_finished(tmp_path, bag, model, monkeypatch):
    """Ctrl-C during the second bag: exit 0 and an evaluation.json of the first bag, marked as stopped."""
    import json
    import shutil

    from nerfdyn_model import evaluate
    from nerfdyn_model.checkpoint import save_checkpoint

    ae = save_checkpoint(tmp_path / 'ae.pt', model)
    bags = [bag, shutil.copytree(bag, tmp_path / 'copy' / 'episode_00001')]
    real = evaluate.scene_frames
    calls = []

    def stop_at_the_second(bag, *rest):
        calls.append(bag)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(bag, *rest)

    monkeypatch.setattr(evaluate, 'scene_frames', stop_at_the_second)
    out = tmp_path / 'eval'
    assert evaluate.main(['--data', *map(str, bags), '--out', str(out), '--checkpoint', str(ae),
                          '--frames-per-bag', '1', '--threads', '1', '--quiet']) == 0
    result = json.loads((out / 'evaluation.json').read_text())
    assert result['stopped'] and result['bags'] == 2 and result['bags_evaluated'] == 1
    assert len(result['frames']) == 1


def test_every_rollout_variant_names_config_fields():
    """Each evaluate variant's overrides are DynamicsConfig fields (a wrong name would fail mid-evaluation)."""
    from dataclasses import replace

    from nerfdyn_model.dynamics import DynamicsConfig
    from nerfdyn_model.rollout_eval import VARIANTS

    for name, (base, overrides) in VARIANTS.items():
        assert base in ('full', 'dense'), name
        cfg = replace(DynamicsConfig(), **overrides)
        assert all(getattr(cfg, k) == v for k, v in overrides.items())
    assert VARIANTS['A_dilated'][1] == {'inference_dilation': 1}


def test_evaluation_results_add_bags_whole():
    """Bags add up per object count: curves per variant, the longest full rollout for the strip, the first
    preview per count; a bag without frames is counted and adds nothing."""
    from nerfdyn_model.evaluate import BagResult, EvaluationResults
    from nerfdyn_model.rollout_eval import Rollout

    def bag(n: int, steps: int, preview: float | None) -> BagResult:
        ro = Rollout(np.arange(steps + 1.0), np.zeros(steps + 1), [None] * (steps + 1))
        grid = None if preview is None else np.full((2, 2), preview)
        rows = [(n, {'psnr': 1.0})] if grid is not None else []
        return BagResult(n, {'full': ro, 'dense': ro}, [f'frame{steps}'], rows, grid)

    results = EvaluationResults()
    for b in (bag(4, 3, 1.0), None, bag(4, 7, 2.0), bag(2, 5, None), bag(4, 5, 3.0)):
        results.add(b)
    assert results.bags == 5
    assert [len(results.curves[4][v]['com']) for v in ('full', 'dense')] == [3, 3]
    assert len(results.curves[2]['full']['mse']) == 1
    assert results.strips[4][1] == ['frame7'] and results.strips[2][1] == ['frame5']
    assert float(results.previews[4][0, 0]) == 1.0 and 2 not in results.previews
    assert len(results.groups[4]) == 3 and 2 not in results.groups
