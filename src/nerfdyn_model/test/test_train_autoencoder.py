"""``train_autoencoder``: DistributedDataParallel on CPU (gloo, 2 processes under torchrun), ``--resume``."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from nerfdyn_model.checkpoint import load_checkpoint
from nerfdyn_model.train_autoencoder import main, parse_overrides

# the tiny test config, as --set arguments
TINY_SET = ['image_size=[32,32]', 'grid=[4,8,8]', 'phi_channels=[4,8,8]', 'phi_dense=[32]', 'nerf_hidden=[32,32]',
            'encoder_hidden=[16]', 'feature_dim=8', 'latent_dim=8', 'coord_features=8', 'nerf_lift=16',
            'samples_per_ray=8', 'rays_per_step=64']


def _args(data: Path, out: Path, steps: int, *extra: str) -> list[str]:
    return ['--data', str(data), '--out', str(out), '--config', 'cpu_mlp', '--steps', str(steps), '--log-every', '2',
            '--checkpoint-every', '3', '--preview-every', '1000', '--holdout-frames', '1', '--threads', '1',
            '--quiet', *extra, '--set', *TINY_SET]


def _torchrun(args: list[str], timeout: float) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items()
           if k not in ('WORLD_SIZE', 'RANK', 'LOCAL_RANK', 'MASTER_ADDR', 'MASTER_PORT')}
    env['OMP_NUM_THREADS'] = '1'
    cmd = [sys.executable, '-m', 'torch.distributed.run', '--standalone', '--nproc_per_node=2',
           '-m', 'nerfdyn_model.train_autoencoder', *args]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def test_parse_overrides():
    got = parse_overrides(['image_size=[32,32]', 'grid=(4,8,8)', 'bf16=true', 'learning_rate=1e-3',
                           "nerf_input=absolute", 'rays_per_step=512'])
    assert got == {'image_size': (32, 32), 'grid': (4, 8, 8), 'bf16': True, 'learning_rate': 1e-3,
                   'nerf_input': 'absolute', 'rays_per_step': 512}


def test_ddp_on_cpu_two_processes(bag_root, tmp_path, tiny_cfg):
    out = tmp_path / 'run'
    proc = _torchrun(_args(bag_root, out, 6), timeout=150)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert '2 process(es)' in proc.stdout
    model, extra = load_checkpoint(out / 'checkpoint.pt', expect=tiny_cfg)
    assert extra['step'] == 6
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['world_size'] == 2 and metrics['step'] == 6 and metrics['final'] is True
    assert [h['step'] for h in metrics['history']] == [2, 4, 6]
    assert all(h['loss'] > 0 for h in metrics['history'])
    state = torch.load(out / 'train_state.pt', weights_only=True)
    assert state['step'] == 6
    assert (out / 'grid_final.png').stat().st_size > 0
    torch.manual_seed(0)
    fresh = type(model)(tiny_cfg)
    assert not torch.equal(model.state_dict()['nerf.color.weight'], fresh.state_dict()['nerf.color.weight'])


def test_resume_continues_the_step_count(bag_root, tmp_path, tiny_cfg):
    out = tmp_path / 'run'
    assert main(_args(bag_root, out, 4)) == 0
    first = json.loads((out / 'metrics.json').read_text())
    assert first['step'] == 4 and first['world_size'] == 1
    before, _ = load_checkpoint(out / 'checkpoint.pt')

    # --set is ignored on resume (the checkpoint's config wins): pass a different one to show it
    assert main(_args(bag_root, out, 7, '--resume')[:-len(TINY_SET) - 1] + ['--set', 'latent_dim=5']) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['step'] == 7
    assert [h['step'] for h in metrics['history']] == [2, 4, 6], 'history continues from the first run'
    assert metrics['train_seconds'] >= first['train_seconds']
    after, extra = load_checkpoint(out / 'checkpoint.pt', expect=tiny_cfg)
    assert extra['step'] == 7 and extra['train_seconds'] == pytest.approx(metrics['train_seconds'], rel=0.1)
    state = torch.load(out / 'train_state.pt', weights_only=True)
    assert state['step'] == 7
    # the optimizer state was restored: Adam counted all 7 steps, not the 3 after resuming
    adam_steps = {int(s['step']) for s in state['optimizer']['state'].values()}
    assert adam_steps == {7}
    name = 'nerf.color.weight'
    assert not torch.equal(before.state_dict()[name], after.state_dict()[name])


def test_resume_without_a_checkpoint_fails_cleanly(bag_root, tmp_path, capsys):
    assert main(_args(bag_root, tmp_path / 'empty', 2, '--resume')) == 2
    assert 'no such checkpoint' in capsys.readouterr().err


def test_bad_override_fails_cleanly(bag_root, tmp_path, capsys):
    assert main(['--data', str(bag_root), '--out', str(tmp_path / 'x'), '--set', 'warp_drive=1']) == 2
    assert 'warp_drive' in capsys.readouterr().err



def test_init_starts_a_new_run_from_a_checkpoint(bag_root, tmp_path, tiny_cfg):
    """--init: the checkpoint's weights and config (--set may flip bf16), a fresh Adam, steps from 0, the
    source recorded; the cosine schedule ends at --final-lr-fraction of the config's rate."""
    first = tmp_path / 'first'
    assert main(_args(bag_root, first, 3)) == 0
    source, _ = load_checkpoint(first / 'checkpoint.pt')
    out = tmp_path / 'second'
    args = _args(bag_root, out, 4, '--init', str(first / 'checkpoint.pt'), '--final-lr-fraction', '0.1')
    args = args[:args.index('--set')] + ['--set', 'bf16=true', 'scenes_per_step=2']   # fields that keep shapes
    assert main(args) == 0
    model, extra = load_checkpoint(out / 'checkpoint.pt')
    assert model.cfg == type(tiny_cfg)(**{**tiny_cfg.to_dict(), 'bf16': True, 'scenes_per_step': 2})
    assert extra['step'] == 4 and extra['init'] == str(first / 'checkpoint.pt') and extra['init_step'] == 3
    state = torch.load(out / 'train_state.pt', weights_only=True)
    assert {int(s['step']) for s in state['optimizer']['state'].values()} == {4}, 'a fresh optimizer'
    assert not torch.equal(source.state_dict()['nerf.color.weight'], model.state_dict()['nerf.color.weight'])
    history = json.loads((out / 'metrics.json').read_text())['history']
    lr0 = tiny_cfg.learning_rate
    # the rate of the step that ended at 2 (index 1 of 4) and 4 (index 3): cosine from lr0 to 0.1 lr0
    expected = [lr0 * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * i / 4))) for i in (1, 3)]
    assert [h['lr'] for h in history] == pytest.approx(expected)


def test_init_rejects_shape_changes_and_resume(bag_root, tmp_path, capsys):
    first = tmp_path / 'first'
    assert main(_args(bag_root, first, 1)) == 0
    args = _args(bag_root, tmp_path / 'x', 1, '--init', str(first / 'checkpoint.pt'))
    assert main(args[:args.index('--set')] + ['--set', 'latent_dim=5']) == 2
    assert 'shape' in capsys.readouterr().err
    assert main(_args(bag_root, tmp_path / 'y', 1, '--init', str(first / 'checkpoint.pt'), '--resume')) == 2
    assert 'pick one' in capsys.readouterr().err
    assert main(_args(bag_root, tmp_path / 'z', 1, '--final-lr-fraction', '0')) == 2
    assert 'final-lr-fraction' in capsys.readouterr().err
    assert main(_args(bag_root, tmp_path / 'w', 1, '--grow')) == 2
    assert '--grow needs --init' in capsys.readouterr().err


def test_init_grow_trains_the_grown_model(bag_root, tmp_path):
    """--init --grow --set image_features=4: the run trains the grown model (CNN included) from the checkpoint."""
    first = tmp_path / 'first'
    assert main(_args(bag_root, first, 1)) == 0
    args = _args(bag_root, tmp_path / 'grown', 2, '--init', str(first / 'checkpoint.pt'), '--grow')
    assert main(args[:args.index('--set')] + ['--set', 'image_features=4']) == 0
    model, extra = load_checkpoint(tmp_path / 'grown' / 'checkpoint.pt')
    assert model.cfg.image_features == 4 and extra['step'] == 2
    assert model.encoder.E.head[0].weight[:, -4:].abs().sum() > 0, 'the new columns were trained'


def test_the_cool_down_holds_the_rate_then_decays_on_cpu_time(tiny_cfg):
    from nerfdyn_model.train_autoencoder import learning_rate

    lr0 = tiny_cfg.learning_rate

    def at(cpu_minutes: float) -> float:
        return learning_rate(tiny_cfg, 10**6, steps=10, floor=0.05, cpu_seconds=cpu_minutes * 60,
                             decay_from_cpu_minutes=40, cpu_minutes=140)

    assert at(0) == at(40) == pytest.approx(lr0), 'held until the cool-down starts, whatever the step count'
    assert at(90) == pytest.approx(lr0 * (0.05 + 0.95 * 0.5)), 'half way: the cosine midpoint'
    assert at(140) == at(200) == pytest.approx(0.05 * lr0)
    rates = [at(m) for m in range(40, 141, 5)]
    assert rates == sorted(rates, reverse=True)
    # without it, the cosine runs over --steps
    assert learning_rate(tiny_cfg, 5, steps=10, floor=0.05) == pytest.approx(lr0 * (0.05 + 0.95 * 0.5))


def test_a_cool_down_past_the_end_is_refused(bag_root, tmp_path, capsys):
    assert main(_args(bag_root, tmp_path / 'c', 1, '--cpu-minutes', '10', '--decay-from-cpu-minutes', '10')) == 2
    assert 'decay-from-cpu-minutes' in capsys.readouterr().err
    assert main(_args(bag_root, tmp_path / 'd', 1, '--decay-from-cpu-minutes', '5')) == 2   # no --cpu-minutes


def test_a_cool_down_run_trains_at_falling_rates(bag_root, tmp_path, tiny_cfg):
    out = tmp_path / 'cool'
    assert main(_args(bag_root, out, 6, '--cpu-minutes', '30', '--decay-from-cpu-minutes', '0',
                      '--final-lr-fraction', '0.1')) == 0
    rates = [h['lr'] for h in json.loads((out / 'metrics.json').read_text())['history']]
    assert len(rates) == 3 and all(0.1 * tiny_cfg.learning_rate <= r <= tiny_cfg.learning_rate for r in rates)
    assert rates == sorted(rates, reverse=True)
