#!/usr/bin/env python3
"""Capacity probe (issue 4): how well can the autoencoder fit ONE frame when trained on it alone?

Fine-tunes a checkpoint (the shipped one by default) on a single frame — all views into the encoder, rays
from all views — and reports that frame's masked PSNR (``evaluate``'s metric) before and after. If this
number is far above what the model reaches on held-out scenes, the encoder, the NeRF's positional
encoding and the samples per ray are not what limits image quality; training across scenes is.

    python benchmarks/model/one_frame_fit.py --bag data/test4/episode_00000 --steps 500
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch

from nerfdyn_common.clean_stop import stops_cleanly
from nerfdyn_model.checkpoint import default_checkpoint, load_checkpoint
from nerfdyn_model.data import find_bags, load_scene_frames, training_sample
from nerfdyn_model.evaluate import evaluate_frame
from nerfdyn_perception.masks import load_object_table

RESULTS = Path(__file__).resolve().parent / 'results' / 'autoencoder_gap'


@stops_cleanly('one_frame_fit')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--bag', required=True, help='a datagen bag; its first frame is fitted')
    p.add_argument('--checkpoint', help='autoencoder to start from (default: the shipped one)')
    p.add_argument('--steps', type=int, default=500)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--threads', type=int, default=1)
    p.add_argument('--out', default=str(RESULTS / 'one_frame_fit.json'), help='JSON (a PNG beside it)')
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    ckpt = Path(args.checkpoint) if args.checkpoint else default_checkpoint()
    model, _ = load_checkpoint(ckpt, bf16=False)
    cfg = replace(model.cfg, holdout_view_probability=0.0, target_views_per_step=4)
    frame = load_scene_frames(find_bags([args.bag]), cfg, progress=False)[0]
    names = load_object_table().names
    before = evaluate_frame(model.eval(), frame, 'cpu', names)['masked_psnr']
    opt = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
    rng = np.random.default_rng(args.seed)
    t0 = time.monotonic()
    model.train()
    for _ in range(args.steps):
        loss, _ = model(training_sample(frame, cfg, rng))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    seconds = time.monotonic() - t0
    after = evaluate_frame(model.eval(), frame, 'cpu', names)
    result = {'benchmark': 'one_frame_fit', 'command': ' '.join(sys.argv), 'checkpoint': str(ckpt),
              'bag': args.bag, 'frame': frame.source, 'num_objects': frame.num_objects, 'steps': args.steps,
              'seed': args.seed, 'threads': args.threads, 'train_seconds': seconds,
              'masked_psnr_before': before, 'masked_psnr_after': after['masked_psnr']}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    rows = [np.concatenate([t, r], axis=1) for t, r in zip(after['targets'], after['renders'], strict=True)]
    image = (np.clip(np.concatenate(rows, axis=0), 0, 1) * 255).astype(np.uint8)
    cv2.imwrite(str(out.with_suffix('.png')), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    print(f'one_frame_fit: masked PSNR {before:.2f} -> {after["masked_psnr"]:.2f} dB after {args.steps} steps '
          f'({seconds:.0f} s); wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
