#!/usr/bin/env python3
"""Which half limits the autoencoder: the decoder, or the encoder's latents? (latent-only refinement)

For each checkpoint and test frame: encode the frame with all its views, then freeze every weight and
optimise only the objects' latents z_j (Adam, starting from the encoder's output) against the same
views, and report the frame's masked PSNR (``evaluate``'s metric) at the given step counts. A large
gain means the decoder could draw the scene but the encoder does not find the latent; a small one
means the decoder itself is the limit.

    python benchmarks/model/latent_refinement.py --checkpoints runs/learning_curve/*/snapshot_40cpumin.pt \
        --data data/test4 --frames 20
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_model.autoencoder import CompositionalAutoencoder, psnr
from nerfdyn_model.checkpoint import load_checkpoint
from nerfdyn_model.data import SceneFrame, find_bags, scene_frames, target_and_mask
from nerfdyn_model.encoder import ObjectState
from nerfdyn_model.refine import refine_latents
from nerfdyn_model.train_autoencoder import frame_tensors
from nerfdyn_perception.masks import Masker, load_object_table

RESULTS = Path(__file__).resolve().parent / 'results' / 'latent_refinement.json'


@torch.no_grad()
def masked_psnr(model: CompositionalAutoencoder, state: ObjectState, frame: SceneFrame) -> float:
    """``evaluate``'s masked PSNR: every view rendered, pixels of the dilated union masks pooled."""
    _, _, proj, _ = frame_tensors(frame, 'cpu')
    H, W = frame.images.shape[1:3]
    errors = []
    for v in range(len(proj)):
        target, mask = target_and_mask(frame, v, model.cfg)
        render = model.render_image(state, proj[v], W, H).numpy()
        errors.append(((render - target) ** 2)[mask])
    return psnr(float(np.concatenate(errors).mean()))


def refine(model: CompositionalAutoencoder, frame: SceneFrame, steps: list[int], lr: float,
           seed: int, photometric_only: bool) -> dict[int, float]:
    """Masked PSNR after each of ``steps`` Adam steps on the latents alone (0: the encoder's output)."""
    images, labels, proj, objs = frame_tensors(frame, 'cpu')
    with torch.no_grad():
        state = model.encode(images, labels, proj, objs)
    wanted = set(steps)
    out = {0: masked_psnr(model, state, frame)} if 0 in wanted else {}

    def record(step: int, current: ObjectState) -> None:
        if step in wanted:
            out[step] = masked_psnr(model, current, frame)
    refine_latents(model, frame, state, max(steps), learning_rate=lr, seed=seed,
                   photometric_only=photometric_only, on_step=record)
    return out


@stops_cleanly('latent_refinement')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--checkpoints', nargs='+', required=True, help='autoencoder checkpoints to compare')
    p.add_argument('--data', nargs='+', required=True, help='test bags; the t = 0 frame of each is used')
    p.add_argument('--frames', type=int, default=20)
    p.add_argument('--steps', type=int, nargs='+', default=[0, 50, 200])
    p.add_argument('--lr', type=float, default=1e-2, help='Adam step size on the latents')
    p.add_argument('--photometric-only', action='store_true',
                   help='the color loss alone (default: the loss the model was trained with)')
    p.add_argument('--threads', type=int, default=1)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--out', default=str(RESULTS))
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    masker = Masker(load_object_table())
    out_path = Path(args.out)
    results = json.loads(out_path.read_text()) if out_path.is_file() else {}
    for ckpt in args.checkpoints:
        model, _ = load_checkpoint(ckpt, bf16=False)
        model.eval()              # refine_latents freezes the weights itself
        frames = [scene_frames(b, model.cfg, masker)[0] for b in find_bags(args.data)][:args.frames]
        t0 = time.monotonic()
        per_frame = [refine(model, f, args.steps, args.lr, args.seed + i, args.photometric_only)
                     for i, f in enumerate(frames)]
        summary = {str(s): float(np.mean([r[s] for r in per_frame])) for s in args.steps}
        loss = 'photometric' if args.photometric_only else 'training'
        results[f'{ckpt} ({loss} loss)'] = {'frames': len(frames), 'lr': args.lr, 'loss': loss,
                              'mean_masked_psnr': summary,
                              'per_frame': [{str(s): r[s] for s in args.steps} for r in per_frame],
                              'seconds': time.monotonic() - t0}
        print(f'latent_refinement: {ckpt}: ' + ', '.join(f'{s} steps {v:.2f} dB' for s, v in summary.items()),
              flush=True)
        out_path.parent.mkdir(parents=True, exist_ok=True)
        out_path.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
