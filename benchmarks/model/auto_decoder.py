#!/usr/bin/env python3
"""How far can the decoder go on its own? An auto-decoder probe: a free latent per object and frame.

No encoder: every object of every training frame gets its own latent z (a parameter, DeepSDF-style),
trained jointly with a fresh decoder f on the autoencoder's own loss (photometric, plus the silhouette
term and background rays when the config has them). Centers and boxes are the visual-hull boxes from
the masks, as the encoder would give them. The masked PSNR on the frames it fits, at marks of training
CPU time, says how well that decoder can draw these scenes when the latent is whatever suits it best;
the learning curve's autoencoders at the same CPU time say how much of it an encoder delivers.

    python benchmarks/model/auto_decoder.py --data data/train4 --frames 200 --label volume --config cpu \\
        --cpu-minutes 15 --marks 2.5 5 10 15
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from latent_refinement import masked_psnr
from tqdm import tqdm

from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_model.autoencoder import CompositionalAutoencoder, state_loss
from nerfdyn_model.config import named_config
from nerfdyn_model.data import SceneFrame, find_bags, scene_frames, training_sample
from nerfdyn_model.encoder import ObjectState
from nerfdyn_model.train_autoencoder import frame_tensors, parse_overrides, set_threads
from nerfdyn_perception.masks import Masker, load_object_table

RESULTS = Path(__file__).resolve().parent / 'results' / 'auto_decoder.json'


@torch.no_grad()
def hull_geometry(model: CompositionalAutoencoder, frame: SceneFrame) -> tuple[torch.Tensor, torch.Tensor]:
    """(m, 3) centers and (m, 2, 3) visual-hull boxes of the frame's objects (what Ω returns besides z)."""
    _, labels, proj, objs = frame_tensors(frame, 'cpu')
    enc = model.encoder
    boxes = enc.hull_boxes(enc.E.point_labels(labels, proj, enc.grid_points.reshape(-1, 3))[2], objs)
    return boxes.mean(dim=1), boxes


def pick_frames(data: list[str], count: int, cfg, seed: int) -> list[SceneFrame]:
    """One random frame from each of the first ``count`` bags (in a seeded order)."""
    masker = Masker(load_object_table())
    bags = find_bags(data)
    rng = np.random.default_rng(seed)
    chosen = [bags[i] for i in rng.permutation(len(bags))[:count]]
    frames = []
    for bag in tqdm(chosen, desc='frames', unit='bag'):
        scene = scene_frames(bag, cfg, masker)
        frames.append(scene[int(rng.integers(len(scene)))])
    return frames


@stops_cleanly('auto_decoder')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--data', nargs='+', required=True, help='training bags (datagen output)')
    p.add_argument('--label', required=True, help='the name of this run in the JSON')
    p.add_argument('--config', default='cpu', help='named config of the decoder (default cpu)')
    p.add_argument('--set', nargs='*', default=[], metavar='FIELD=VALUE', help='config overrides')
    p.add_argument('--frames', type=int, default=200)
    p.add_argument('--eval-frames', type=int, default=10, help='fitted frames scored at each mark')
    p.add_argument('--cpu-minutes', type=float, default=15.0)
    p.add_argument('--marks', type=float, nargs='+', default=[2.5, 5.0, 10.0, 15.0], help='CPU-minutes')
    p.add_argument('--latent-lr', type=float, default=1e-2, help='Adam step size on the free latents')
    p.add_argument('--threads', type=int, default=1)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--out', default=str(RESULTS))
    args = p.parse_args(argv)
    if args.frames < 1 or not 0 < args.eval_frames <= args.frames or args.cpu_minutes <= 0:
        p.error('need --frames >= 1, 0 < --eval-frames <= --frames and --cpu-minutes > 0')
    set_threads(args.threads)
    torch.manual_seed(args.seed)
    cfg = named_config(args.config, **parse_overrides(args.set))
    model = CompositionalAutoencoder(cfg)
    frames = pick_frames(args.data, args.frames, cfg, args.seed)
    geometry = [hull_geometry(model, f) for f in frames]
    latents = torch.nn.ParameterList(torch.nn.Parameter(torch.randn(len(f.object_labels), cfg.latent_dim) * 0.01)
                                     for f in frames)
    optimizer = torch.optim.Adam([{'params': model.nerf.parameters(), 'lr': cfg.learning_rate},
                                  {'params': latents.parameters(), 'lr': args.latent_lr}])
    # Adam skips parameters whose grad is None: only the sampled frame's latents move in a step
    sample_cfg = replace(cfg, holdout_view_probability=0.0)
    rng = np.random.default_rng(args.seed)
    marks = sorted(m for m in args.marks if m <= args.cpu_minutes)
    curve, step, cpu = [], 0, 0.0

    def state_of(i: int) -> ObjectState:
        centers, boxes = geometry[i]
        return ObjectState(latents[i], centers, boxes, torch.tensor(frames[i].object_labels, dtype=torch.long))

    bar = tqdm(total=round(args.cpu_minutes * 60), unit='cpu-s', mininterval=5.0)
    model.train()
    while cpu < args.cpu_minutes * 60:
        t = time.process_time()
        i = int(rng.integers(len(frames)))
        sample = training_sample(frames[i], sample_cfg, rng)
        if len(sample.pixels):
            loss = state_loss(model, state_of(i), sample, cfg.silhouette_weight)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            step += 1
        cpu += time.process_time() - t
        bar.update(min(int(cpu), bar.total) - bar.n)
        if marks and cpu >= marks[0] * 60:
            model.eval()
            with torch.no_grad():
                scores = [masked_psnr(model, replace(state_of(j), latents=latents[j].detach()), frames[j])
                          for j in range(args.eval_frames)]
            model.train()
            curve.append({'cpu_minutes': marks.pop(0), 'step': step, 'masked_psnr': float(np.mean(scores))})
            bar.write(f'auto_decoder {args.label}: {curve[-1]["cpu_minutes"]:g} CPU-min, step {step}, '
                      f'masked PSNR {curve[-1]["masked_psnr"]:.2f} dB')
    bar.close()
    out_path = Path(args.out)
    results = json.loads(out_path.read_text()) if out_path.is_file() else {}
    results[args.label] = {'config': args.config, 'set': args.set, 'decoder': cfg.decoder,
                           'nerf_conditioning': cfg.nerf_conditioning, 'frames': len(frames),
                           'eval_frames': args.eval_frames, 'latent_lr': args.latent_lr, 'seed': args.seed,
                           'threads': args.threads, 'steps_per_cpu_second': step / max(cpu, 1e-9), 'curve': curve,
                           'command': ' '.join(sys.argv)}
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
