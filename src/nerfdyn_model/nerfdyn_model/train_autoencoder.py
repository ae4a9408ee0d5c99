"""``train_autoencoder``: train Ω + the compositional NeRF on datagen bags (paper Appendix B).

Masks come from the perception color thresholds, rays from the dilated union masks, the target is
I ∘ M_tot, the optimizer Adam. Runs on CPU (default), ``--device cuda``, or multi-process under
``torchrun`` (DistributedDataParallel; gloo on CPU, NCCL on GPUs). Writes into ``--out``:
``checkpoint.pt`` (latest weights), ``train_state.pt`` (optimizer, for ``--resume``),
``metrics.json`` and ``grid_XXXXXX.png`` (ground truth | reconstruction | a held-out view).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from nerfdyn_common.clean_stop import stops_cleanly, write_text_atomic
from nerfdyn_model.autoencoder import CompositionalAutoencoder, TrainingSample, psnr
from nerfdyn_model.checkpoint import load_checkpoint, save_checkpoint, torch_save_atomic
from nerfdyn_model.config import CONFIGS, named_config
from nerfdyn_model.data import SceneFrame, find_bags, load_scene_frames, target_and_mask, training_sample


def set_threads(threads: int) -> None:
    if threads > 0:
        torch.set_num_threads(threads)


def frame_tensors(frame: SceneFrame, device) -> tuple:
    images = torch.from_numpy(frame.images).permute(0, 3, 1, 2).float().div(255.0).to(device)
    labels = torch.from_numpy(frame.labels.astype(np.int64)).to(device)
    proj = torch.from_numpy(frame.projections).to(device)
    objs = torch.tensor(frame.object_labels, dtype=torch.long, device=device)
    return images, labels, proj, objs


@torch.no_grad()
def preview(model: CompositionalAutoencoder, frame: SceneFrame, device, scale: int = 3) -> np.ndarray:
    """BGR grid, one row per view: target I ∘ M_tot | reconstruction (all views in) | held out (view not in)."""
    images, labels, proj, objs = frame_tensors(frame, device)
    V = images.shape[0]
    H, W = frame.images.shape[1:3]
    state = model.encode(images, labels, proj, objs)
    targets, recons, novels = [], [], []
    for v in range(V):
        others = [u for u in range(V) if u != v]
        held = model.encode(images[others], labels[others], proj[others], objs)
        targets.append(target_and_mask(frame, v, model.cfg)[0])
        recons.append(model.render_image(state, proj[v], W, H).cpu().numpy())
        novels.append(model.render_image(held, proj[v], W, H).cpu().numpy())
    return preview_grid(targets, recons, novels, scale)


def preview_grid(targets: list[np.ndarray], recons: list[np.ndarray], novels: list[np.ndarray],
                 scale: int = 3) -> np.ndarray:
    """BGR grid of per-view (H, W, 3) RGB images in [0, 1]: a row per view, target | reconstruction | held out."""
    rows = [np.concatenate(row, axis=1) for row in zip(targets, recons, novels, strict=True)]
    grid = (np.clip(np.concatenate(rows, axis=0), 0, 1) * 255).astype(np.uint8)
    grid = cv2.resize(grid, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    return cv2.cvtColor(grid, cv2.COLOR_RGB2BGR)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='train_autoencoder', description=__doc__.split('\n\n')[0])
    p.add_argument('--data', nargs='+', required=True, help='bag directories or folders of bags (datagen output)')
    p.add_argument('--out', required=True, help='run directory (checkpoints, metrics, PNG grids)')
    p.add_argument('--config', default='cpu', choices=sorted(CONFIGS), help='named config (default cpu)')
    p.add_argument('--set', nargs='*', default=[], metavar='FIELD=VALUE',
                   help='config overrides, e.g. rays_per_step=512 bf16=true')
    p.add_argument('--steps', type=int, default=100000, help='stop after this many steps')
    p.add_argument('--minutes', type=float, default=0.0, help='stop after this wall time (0 = no limit)')
    p.add_argument('--cpu-minutes', type=float, default=0.0,
                   help="stop after this much of the process's CPU time spent in training steps (0 = no limit; "
                        'evaluation, previews and checkpoints do not count)')
    p.add_argument('--snapshots', type=float, nargs='*', default=[], metavar='CPU_MINUTES',
                   help='also keep snapshot_<M>cpumin.pt when the training CPU time passes each M (learning curves)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--device', default='cpu', help="'cpu' or 'cuda' (default cpu)")
    p.add_argument('--threads', type=int, default=0, help='torch CPU threads (default: torch decides)')
    p.add_argument('--every', type=int, default=1, help='use every n-th frame of each bag')
    p.add_argument('--holdout-frames', type=int, default=16, help='frames kept out of training for monitoring')
    p.add_argument('--log-every', type=int, default=50)
    p.add_argument('--checkpoint-every', type=int, default=500)
    p.add_argument('--preview-every', type=int, default=2000)
    p.add_argument('--resume', action='store_true', help='continue from --out/checkpoint.pt and train_state.pt')
    p.add_argument('--init', metavar='CHECKPOINT',
                   help="start from this checkpoint's weights and config (--set may change fields that keep "
                        'the shapes, e.g. bf16=true) with a fresh optimizer; --steps counts the new steps')
    p.add_argument('--grow', action='store_true',
                   help='with --init: --set may add weights (e.g. image_features=16); the new ones start so '
                        'that the model computes what the checkpoint did (new input columns 0)')
    p.add_argument('--final-lr-fraction', type=float, default=1.0,
                   help='cosine learning-rate decay over --steps down to this fraction (default 1: constant)')
    p.add_argument('--decay-from-cpu-minutes', type=float, default=None, metavar='M',
                   help='a cool-down on CPU time instead of steps: the rate holds until M training CPU-minutes, '
                        'then decays by a cosine to --final-lr-fraction at --cpu-minutes (a resumed run keeps '
                        'its clock, so M may lie before the resume point)')
    p.add_argument('--object-table', help='object table YAML for the color masks (default: the sim palette)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    return p


def make_optimizer(model: torch.nn.Module, learning_rate: float) -> torch.optim.Optimizer:
    """Adam, fused: one kernel over all tensors (2.5 against 16.6 ms a step for the
    ``cpu`` model's 3.8 M weights on one EPYC core; the same update up to rounding)."""
    return torch.optim.Adam(model.parameters(), lr=learning_rate, fused=True)


def parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, _, value = item.partition('=')
        try:
            out[key] = json.loads(value.replace('(', '[').replace(')', ']'))
        except json.JSONDecodeError:
            out[key] = value
        if isinstance(out[key], list):
            out[key] = tuple(out[key])
    return out


@stops_cleanly('train_autoencoder')
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    distributed = 'WORLD_SIZE' in os.environ and int(os.environ['WORLD_SIZE']) > 1
    rank, world = 0, 1
    device = torch.device(args.device)
    if distributed:
        dist.init_process_group('nccl' if device.type == 'cuda' else 'gloo')
        rank, world = dist.get_rank(), dist.get_world_size()
        if device.type == 'cuda':
            device = torch.device('cuda', int(os.environ.get('LOCAL_RANK', 0)))
    set_threads(args.threads)
    torch.manual_seed(args.seed)
    out = Path(args.out)
    main_process = rank == 0
    try:
        if args.resume and args.init:
            raise ValueError('--resume continues --out; --init starts a new run from a checkpoint: pick one')
        if args.grow and not args.init:
            raise ValueError('--grow needs --init (the checkpoint to grow from)')
        if not 0.0 < args.final_lr_fraction <= 1.0:
            raise ValueError(f'--final-lr-fraction must be in (0, 1], got {args.final_lr_fraction}')
        if args.decay_from_cpu_minutes is not None and not 0.0 <= args.decay_from_cpu_minutes < args.cpu_minutes:
            raise ValueError('--decay-from-cpu-minutes needs 0 <= M < --cpu-minutes, got '
                             f'M={args.decay_from_cpu_minutes} with --cpu-minutes {args.cpu_minutes}')
        overrides = parse_overrides(args.set)
        cfg = named_config(args.config, **overrides)
        if args.resume:
            model, extra = load_checkpoint(out / 'checkpoint.pt')
            cfg = model.cfg
        elif args.init:
            model, extra = load_checkpoint(args.init, grow=args.grow, **overrides)
            cfg = model.cfg
        else:
            model, extra = CompositionalAutoencoder(cfg), {}
        frames = load_scene_frames(find_bags(args.data), cfg, args.every, args.object_table,
                                   progress=main_process and not args.quiet)
    except (OSError, ValueError, RuntimeError) as exc:   # CheckpointError is a RuntimeError
        print(f'train_autoencoder: {exc}', file=sys.stderr)
        return 2
    order = np.random.default_rng(args.seed).permutation(len(frames))
    held = [frames[i] for i in order[:args.holdout_frames]]
    train = [frames[i] for i in order[args.holdout_frames:]] or frames
    model.to(device)
    optimizer = make_optimizer(model, cfg.learning_rate)
    floor = args.final_lr_fraction
    scene_cfg = replace(cfg, rays_per_step=cfg.rays_per_step // cfg.scenes_per_step)

    def rate(at_step: int, cpu_seconds: float) -> float:
        return learning_rate(cfg, at_step, steps=args.steps, floor=floor, cpu_seconds=cpu_seconds,
                             decay_from_cpu_minutes=args.decay_from_cpu_minutes, cpu_minutes=args.cpu_minutes)
    step, history = 0, []
    if args.resume and (out / 'train_state.pt').is_file():
        state = torch.load(out / 'train_state.pt', map_location=device, weights_only=True)
        optimizer.load_state_dict(state['optimizer'])
        for group in optimizer.param_groups:   # a state saved by the unfused Adam would switch it off
            group.update(fused=True, foreach=None)
        step = int(state['step'])
        history = json.loads((out / 'metrics.json').read_text()).get('history', []) \
            if (out / 'metrics.json').is_file() else []
    rng = np.random.default_rng([args.seed, rank, step])   # a resumed run continues with new samples
    # The grid buffers are constants: no need to broadcast them every step.
    net = DistributedDataParallel(model, broadcast_buffers=False) if distributed else model
    if main_process:
        out.mkdir(parents=True, exist_ok=True)
        print(f'train_autoencoder: config {cfg.name}, {len(train)} training frames, {len(held)} held out, '
              f'{sum(p.numel() for p in model.parameters()):,} parameters, {world} process(es) on {device}, '
              f'{torch.get_num_threads()} threads', flush=True)
    t_start, start_step = time.monotonic(), step
    # --init: the new run's clock and step count start at 0; where its weights came from is recorded
    spent_before = 0.0 if args.init else float(extra.get('train_seconds', 0.0))
    cpu_spent = 0.0 if args.init else float(extra.get('train_cpu_seconds', 0.0))   # in training steps only
    snapshots = sorted(m for m in args.snapshots if m * 60 > cpu_spent)
    init_extra = {k: v for k, v in extra.items() if k.startswith('init')}
    if args.init:
        init_extra = {'init': str(args.init), 'init_step': int(extra.get('step', 0)),
                      'init_train_seconds': float(extra.get('train_seconds', 0.0))}
    bar = tqdm(total=args.steps, initial=step, disable=not main_process or args.quiet, unit='step')
    window: list[float] = []

    def save(final: bool = False) -> None:
        seconds = spent_before + time.monotonic() - t_start
        save_checkpoint(out / 'checkpoint.pt', model, {**init_extra, 'step': step, 'train_seconds': seconds,
                                                       'train_cpu_seconds': cpu_spent, 'seed': args.seed,
                                                       'command': ' '.join(sys.argv)})
        torch_save_atomic({'optimizer': optimizer.state_dict(), 'step': step}, out / 'train_state.pt')
        held_mse = evaluate_held(model, held[:8], device, cfg) if held else float('nan')
        metrics = {'config': cfg.to_dict(), 'step': step, 'train_seconds': seconds, 'train_cpu_seconds': cpu_spent,
                   'steps_per_second': (step - start_step) / max(time.monotonic() - t_start, 1e-9),
                   'held_out_ray_psnr': psnr(held_mse), 'frames': len(train), 'world_size': world,
                   'threads': torch.get_num_threads(), 'final': final, 'history': history}
        write_text_atomic(out / 'metrics.json', json.dumps(metrics, indent=2))

    try:
        while step < args.steps:
            stop = (bool(args.minutes) and time.monotonic() - t_start > args.minutes * 60) or \
                (bool(args.cpu_minutes) and cpu_spent > args.cpu_minutes * 60)
            if distributed:   # rank 0's clock decides for everyone, or a rank is left waiting in a collective
                flag = torch.tensor([float(stop)], device=device if device.type == 'cuda' else 'cpu')
                dist.broadcast(flag, src=0)
                stop = bool(flag.item())
            if stop:
                break
            cpu_at = time.process_time()
            model.train()
            for group in optimizer.param_groups:
                group['lr'] = rate(step, cpu_spent)
            batch = [draw_sample(train, scene_cfg, rng, device) for _ in range(cfg.scenes_per_step)]
            loss, rgb = net(batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            optimizer.step()
            step += 1
            # the log's PSNR is photometric whatever else the loss holds
            window.append(float(((rgb.detach() - torch.cat([b.target_rgb for b in batch])) ** 2).mean()))
            cpu_spent += time.process_time() - cpu_at
            if main_process and snapshots and cpu_spent >= snapshots[0] * 60:
                save_checkpoint(out / f'snapshot_{snapshots.pop(0):g}cpumin.pt', model,
                                {'step': step, 'train_cpu_seconds': cpu_spent, 'seed': args.seed,
                                 'train_seconds': spent_before + time.monotonic() - t_start})
            bar.update()
            if step % args.log_every == 0 and main_process:
                mse = float(np.mean(window))
                window.clear()
                history.append({'step': step, 'seconds': spent_before + time.monotonic() - t_start,
                                'cpu_seconds': cpu_spent, 'loss': mse,
                                'psnr': psnr(mse), 'lr': optimizer.param_groups[0]['lr']})
                bar.set_postfix(loss=f'{mse:.4f}', psnr=f'{psnr(mse):.1f}dB')
            if main_process and step % args.checkpoint_every == 0:
                save()
            if main_process and held and step % args.preview_every == 0:
                cv2.imwrite(str(out / f'grid_{step:06d}.png'), preview(model, held[0], device))
    except KeyboardInterrupt:
        bar.close()
        if main_process:   # the weights of the last finished step, and the optimiser: --resume goes on from here
            save()
            print(f'train_autoencoder: stopped at step {step}; checkpoint and train state in {out} '
                  f'(--resume --out {out} continues)', file=sys.stderr, flush=True)
        raise
    bar.close()
    if main_process:
        save(final=True)
        if held:
            cv2.imwrite(str(out / 'grid_final.png'), preview(model, held[0], device))
        print(f'train_autoencoder: {step} steps, checkpoint {out / "checkpoint.pt"}', flush=True)
    if distributed:
        dist.destroy_process_group()
    return 0


def learning_rate(cfg, step: int, *, steps: int, floor: float = 1.0, cpu_seconds: float = 0.0,
                  decay_from_cpu_minutes: float | None = None, cpu_minutes: float = 0.0) -> float:
    """The rate of training step ``step``: the config's warm-up, then a cosine from ``cfg.learning_rate``
    down to ``floor`` times it, over ``steps`` steps, or (``decay_from_cpu_minutes`` set) held until that
    much training CPU time and decayed from there until ``cpu_minutes``."""
    if decay_from_cpu_minutes is None:
        progress = min(step / max(steps, 1), 1.0)
    else:   # on the training CPU clock, so the cool-down ends where --cpu-minutes stops the run
        start = decay_from_cpu_minutes * 60
        progress = min(max(cpu_seconds - start, 0.0) / max(cpu_minutes * 60 - start, 1e-9), 1.0)
    warm = min(1.0, (step + 1) / cfg.warmup_steps) if cfg.warmup_steps else 1.0
    return warm * cfg.learning_rate * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress)))


def draw_sample(frames: list[SceneFrame], cfg, rng: np.random.Generator, device) -> TrainingSample:
    """A training sample of a random frame (redrawn while its chosen views show no object pixel: the
    loss would be NaN)."""
    while True:
        sample = training_sample(frames[int(rng.integers(len(frames)))], cfg, rng)
        if len(sample.pixels):
            return sample.to(device)


@torch.no_grad()
def evaluate_held(model: CompositionalAutoencoder, frames: list[SceneFrame], device, cfg) -> float:
    """Mean ray MSE on held-out frames (all views in, rays from every view's dilated mask)."""
    model.eval()
    rng = np.random.default_rng(0)
    eval_cfg = replace(cfg, holdout_view_probability=0.0, target_views_per_step=4, rays_per_step=4096)
    errs = []
    for f in frames:
        sample = training_sample(f, eval_cfg, rng).to(device)
        errs.append(float(((model(sample)[1] - sample.target_rgb) ** 2).mean()))
    model.train()
    return float(np.mean(errs))


if __name__ == '__main__':
    sys.exit(main())
