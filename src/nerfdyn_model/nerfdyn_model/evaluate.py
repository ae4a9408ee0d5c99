"""``evaluate --data BAGS --out DIR [--checkpoint C] [--dump DIR] [--rollouts]``: the model on test bags.

Per bag, at t = 0 (or ``--frames-per-bag`` frames): masked PSNR on the observed views (encoder sees
all views), PSNR on each view left out of the encoder input, and the center-of-mass error
(x_com from the density on X_h, docs/design.md, vs ground truth). Results are grouped by the number
of objects in the scene. Metric definitions follow docs/design.md: masked PSNR is computed over the
pixels of the dilated union mask, prediction vs I ∘ M_tot, pooled over the frame's views.

With ``--rollouts`` it also runs the dynamics model open loop from t = 0 over each episode's recorded
pusher motions (full model and the paper's three ablations; nerfdyn_model.rollout_eval) and writes
``com_error.png`` (paper Fig. 4/8), ``image_error.png`` and ``strip_<n>_objects.png`` (Fig. 5).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from nerfdyn_common.clean_stop import stops_cleanly, write_text_atomic
from nerfdyn_model.autoencoder import CompositionalAutoencoder, psnr
from nerfdyn_model.checkpoint import (
    CheckpointError,
    default_checkpoint,
    default_dynamics_checkpoint,
    load_checkpoint,
    load_dynamics,
)
from nerfdyn_model.data import SceneFrame, find_bags, scene_frames, target_and_mask
from nerfdyn_model.refine import refine_latents
from nerfdyn_model.rollout_eval import VARIANTS as ROLLOUT_VARIANTS
from nerfdyn_model.rollout_eval import (
    plot_curves,
    prediction_strip,
    psnr_curve,
    rollout_episode,
    summarize_curves,
    weighted_mean,
)
from nerfdyn_model.train_autoencoder import frame_tensors, preview_grid
from nerfdyn_model.world_model import WorldModel
from nerfdyn_perception.masks import Masker, load_object_table


def _strip(images: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(images, axis=1)


@torch.no_grad()
def evaluate_frame(model: CompositionalAutoencoder, frame: SceneFrame, device, label_names: tuple[str, ...],
                   refine_steps: int = 0, refine_lr: float = 1e-2) -> dict:
    """Metrics of one frame, plus the images behind them (renders, targets, masks; one per view).

    ``label_names``: the object table's names (label k is ``label_names[k - 1]``). ``refine_steps`` > 0:
    every encoding is refined that many steps against the views the encoder saw (nerfdyn_model.refine),
    so the held-out view is still one the latents never fitted.
    """
    images, labels, proj, objs = frame_tensors(frame, device)
    V = images.shape[0]
    H, W = frame.images.shape[1:3]

    def encode(views: list[int]):
        state = model.encode(images[views], labels[views], proj[views], objs)
        seen = replace(frame, images=frame.images[views], labels=frame.labels[views],
                       projections=frame.projections[views])
        return refine_latents(model, seen, state, refine_steps, learning_rate=refine_lr)
    state = encode(list(range(V)))
    renders, held_renders, targets, masks = [], [], [], []
    for v in range(V):
        target, mask = target_and_mask(frame, v, model.cfg)
        targets.append(target)
        masks.append(mask)
        renders.append(model.render_image(state, proj[v], W, H).cpu().numpy())
        held = encode([u for u in range(V) if u != v])
        held_renders.append(model.render_image(held, proj[v], W, H).cpu().numpy())
    mask_all = np.stack(masks)
    target_all = np.stack(targets)
    observed_mse = float(((np.stack(renders) - target_all) ** 2)[mask_all].mean())
    held_mse = float(((np.stack(held_renders) - target_all) ** 2)[mask_all].mean())
    com = model.centers_of_mass(state).cpu().numpy()
    names = [label_names[k - 1] for k in frame.object_labels]
    errors = np.linalg.norm(com - frame.gt_centers, axis=1) * 100.0    # cm (NaN: empty occupancy or no truth)
    return {
        'source': frame.source,
        'num_objects': frame.num_objects,
        'masked_psnr': psnr(observed_mse),
        'heldout_view_psnr': psnr(held_mse),
        'com_error_cm': {n: float(e) for n, e in zip(names, errors, strict=True)},
        'renders': renders, 'held_renders': held_renders, 'targets': targets, 'masks': masks,
    }


def summarize(rows: list[dict], pusher: str) -> dict:
    def mean(values):
        values = [v for v in values if np.isfinite(v)]
        return float(np.mean(values)) if values else float('nan')

    box_errors = [e for r in rows for n, e in r['com_error_cm'].items() if n != pusher]
    pusher_errors = [r['com_error_cm'][pusher] for r in rows if pusher in r['com_error_cm']]
    return {
        'frames': len(rows),
        'masked_psnr_mean': mean([r['masked_psnr'] for r in rows]),
        'heldout_view_psnr_mean': mean([r['heldout_view_psnr'] for r in rows]),
        'com_error_cm_mean': mean(box_errors),
        'com_error_cm_median': float(np.nanmedian(box_errors)) if box_errors else float('nan'),
        'com_error_pusher_cm_mean': mean(pusher_errors),
        'empty_occupancy_objects': int(sum(not np.isfinite(e) for e in box_errors)),
    }


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='evaluate', description=__doc__.split('\n\n')[0])
    p.add_argument('--data', nargs='+', required=True, help='test bags or folders of bags')
    p.add_argument('--out', required=True, help='output folder (evaluation.json, PNG grids)')
    p.add_argument('--checkpoint', help='autoencoder checkpoint (default: the shipped one)')
    p.add_argument('--dump', help='also save <frame>_render.png, <frame>_target.png, <frame>_mask.png here')
    p.add_argument('--frames-per-bag', type=int, default=1, help='frames from the start of each bag (default 1: t=0)')
    p.add_argument('--refine-steps', type=int, default=0,
                   help='test-time latent refinement steps for every encoding (default 0: the encoder alone)')
    p.add_argument('--refine-lr', type=float, default=1e-2, help='Adam step size of the refinement')
    p.add_argument('--rollouts', action='store_true', help='also evaluate open-loop dynamics rollouts')
    p.add_argument('--rollouts-only', action='store_true', help='skip the t = 0 autoencoder metrics')
    p.add_argument('--dynamics-full', help='dynamics checkpoint of the full model (default: shipped)')
    p.add_argument('--dynamics-dense', help='dynamics checkpoint of the dense-A ablation (default: shipped)')
    p.add_argument('--variants', nargs='+', default=list(ROLLOUT_VARIANTS), choices=list(ROLLOUT_VARIANTS))
    p.add_argument('--max-steps', type=int, default=50, help='rollout horizon (default 50 or the episode end)')
    p.add_argument('--image-every', type=int, default=1, help='masked image error every n-th step')
    p.add_argument('--device', default='cpu')
    p.add_argument('--threads', type=int, default=0)
    p.add_argument('--quiet', action='store_true')
    return p


def _png(path: Path, rgb: np.ndarray) -> None:
    cv2.imwrite(str(path), cv2.cvtColor((np.clip(rgb, 0, 1) * 255).round().astype(np.uint8), cv2.COLOR_RGB2BGR))


@stops_cleanly('evaluate')
def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.refine_steps < 0 or not args.refine_lr > 0:
        parser.error('--refine-steps must be >= 0 and --refine-lr > 0')
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    try:
        ckpt = Path(args.checkpoint) if args.checkpoint else default_checkpoint()
        model, extra = load_checkpoint(ckpt, map_location=args.device, bf16=False)   # evaluated in fp32
        bags = find_bags(args.data)
    except (CheckpointError, FileNotFoundError) as exc:
        print(f'evaluate: {exc}', file=sys.stderr)
        return 2
    model.to(args.device).eval()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.dump:
        Path(args.dump).mkdir(parents=True, exist_ok=True)
    masker = Masker(load_object_table())
    pusher = masker.table.names[(masker.table.pusher_label or 1) - 1]
    t0 = time.monotonic()
    rollout_models = {}
    if args.rollouts or args.rollouts_only:
        try:
            nets = {v: load_dynamics(Path(p) if p else default_dynamics_checkpoint(v))[0]
                    for v, p in (('full', args.dynamics_full), ('dense', args.dynamics_dense))
                    if any(ROLLOUT_VARIANTS[x][0] == v for x in args.variants)}
        except CheckpointError as exc:
            print(f'evaluate: {exc}', file=sys.stderr)
            return 2
        for name in args.variants:
            base, overrides = ROLLOUT_VARIANTS[name]
            rollout_models[name] = WorldModel(model, nets[base], device=args.device).with_dynamics(**overrides) \
                if overrides else WorldModel(model, nets[base], device=args.device)
    results, stopped = EvaluationResults(), False
    try:
        for bag in tqdm(bags, desc='evaluate', unit='bag', disable=args.quiet):
            results.add(_evaluate_bag(bag, args, model, masker, rollout_models))
    except KeyboardInterrupt:
        stopped = True      # the bags finished so far are written below; stops_cleanly reports the stop
        print(f'evaluate: stopped after {results.bags} of {len(bags)} bags; writing what those give',
              file=sys.stderr, flush=True)
    for n, grid in results.previews.items():
        cv2.imwrite(str(out / f'grid_{n}_objects.png'), grid)
    result = {
        'checkpoint': str(ckpt),
        'checkpoint_info': extra,
        'config': model.cfg.to_dict(),
        'bags': len(bags),
        'bags_evaluated': results.bags,
        'stopped': stopped,
        'refine_steps': args.refine_steps,
        'refine_lr': args.refine_lr,
        'seconds': time.monotonic() - t0,
        'machine': {'cpu_count': os.cpu_count(), 'torch_threads': torch.get_num_threads(), 'device': args.device},
        'by_num_objects': {str(n): summarize(rows, pusher) for n, rows in sorted(results.groups.items())},
        'frames': [r for n in sorted(results.groups) for r in results.groups[n]],
    }
    if rollout_models:
        summary = {str(n): {v: {'com_error_cm': summarize_curves(c['com'], args.max_steps),
                                'image_mse': summarize_curves(c['mse'], args.max_steps)}
                            for v, c in per.items()} for n, per in sorted(results.curves.items())}
        for n, per in summary.items():
            for v, res in per.items():
                res['image_psnr_db'] = {'mean': psnr_curve(res['image_mse']['mean'])}
                res['com_error_cm']['weighted_mean_steps_1_20'] = weighted_mean(res['com_error_cm'], 1, 20)
                # every episode's own curve, so two models can be compared episode by episode later
                res['com_error_cm']['per_episode'] = [[round(float(x), 4) if np.isfinite(x) else None for x in c]
                                                      for c in results.curves[int(n)][v]['com']]
        result['rollouts'] = {'max_steps': args.max_steps, 'variants': {v: ROLLOUT_VARIANTS[v] for v in args.variants},
                              'by_num_objects': summary}
        plot_curves(summary, 'com_error_cm', 'CoM error (cm)', out / 'com_error.png',
                    'open-loop center-of-mass error')
        plot_curves(summary, 'image_psnr_db', 'masked PSNR (dB)', out / 'image_error.png',
                    'open-loop masked image error')
        for n, (ro, frames) in results.strips.items():
            cv2.imwrite(str(out / f'strip_{n}_objects.png'), prediction_strip(rollout_models['full'], ro, frames))
    write_text_atomic(out / 'evaluation.json', json.dumps(result, indent=2))
    for n, per in result.get('rollouts', {}).get('by_num_objects', {}).items():
        for v, res in per.items():
            curve = res['com_error_cm']
            at = {t: curve['mean'][t] for t in (1, 10, 20) if t < len(curve['mean']) and curve['mean'][t] is not None}
            ci = curve['ci95'][20] if len(curve['ci95']) > 20 else None
            print(f'{n} objects, {v}: CoM error ' + ', '.join(f'step {t} {e:.2f} cm (n={curve["episodes"][t]})'
                                                          for t, e in at.items())
                  + (f', step 20 95 % interval {ci[0]:.2f}-{ci[1]:.2f} cm' if ci else '')
                  + (f', steps 1-20 weighted {curve["weighted_mean_steps_1_20"]:.2f} cm'
                     if curve.get('weighted_mean_steps_1_20') is not None else ''))
    for n, s in result['by_num_objects'].items():
        print(f'{n} objects: {s["frames"]} frames, masked PSNR {s["masked_psnr_mean"]:.2f} dB, held-out view '
              f'{s["heldout_view_psnr_mean"]:.2f} dB, CoM error {s["com_error_cm_mean"]:.2f} cm '
              f'(pusher {s["com_error_pusher_cm_mean"]:.2f} cm)')
    print(f'evaluate: wrote {out / "evaluation.json"}' + (f' ({results.bags} of {len(bags)} bags)' if stopped else ''))
    if stopped:
        raise KeyboardInterrupt
    return 0


@dataclass
class BagResult:
    """One bag's evaluation: its object count, each variant's rollout, its frames, its t = 0 rows and the
    preview grid of its first scored frame (None without t = 0 metrics)."""

    num_objects: int
    rollouts: dict
    frames: list
    rows: list[tuple[int, dict]]
    preview: np.ndarray | None


@dataclass
class EvaluationResults:
    """What the evaluated bags add up to, per object count: the rollout curves of each variant, the longest
    full-model rollout (for the strip), the t = 0 rows and the first preview grid. A bag is added whole, so a
    stop in the middle of one leaves the results of the bags before it as they were."""

    curves: dict = field(default_factory=lambda: defaultdict(lambda: defaultdict(lambda: {'com': [], 'mse': []})))
    strips: dict = field(default_factory=dict)
    groups: dict = field(default_factory=lambda: defaultdict(list))
    previews: dict = field(default_factory=dict)
    bags: int = 0

    def add(self, bag: BagResult | None) -> None:
        """Count the bag and add what it gave (None: a bag without usable frames)."""
        self.bags += 1
        if bag is None:
            return
        n = bag.num_objects
        for name, ro in bag.rollouts.items():
            self.curves[n][name]['com'].append(ro.com_error_cm)
            self.curves[n][name]['mse'].append(ro.image_mse)
            best = self.strips.get(n)
            if name == 'full' and (best is None or len(ro.states) > len(best[0].states)):
                self.strips[n] = (ro, bag.frames)
        for objects, row in bag.rows:
            self.groups[objects].append(row)
        if bag.preview is not None and bag.rows:
            self.previews.setdefault(bag.rows[0][0], bag.preview)


def _evaluate_bag(bag, args, model, masker, rollout_models: dict) -> BagResult | None:
    """One bag's rollouts (``rollout_models``, by variant) and t = 0 frames, per ``args``; None if the bag has
    no usable frame. With ``args.dump`` its renders, targets and masks are written as PNGs."""
    frames = scene_frames(bag, model.cfg, masker)
    if not frames:
        return None
    rollouts = {name: rollout_episode(wm, frames, masker.table.pusher_label, args.max_steps, args.image_every)
                for name, wm in rollout_models.items()}
    rows, preview = [], None
    dump = Path(args.dump) if args.dump else None
    if not args.rollouts_only:
        for frame in frames[:args.frames_per_bag]:
            row = evaluate_frame(model, frame, args.device, masker.table.names, args.refine_steps, args.refine_lr)
            if dump:
                stem = f'{Path(bag).name}_{frame.source.rsplit(":", 1)[1]}'
                _png(dump / f'{stem}_render.png', _strip(row['renders']))
                _png(dump / f'{stem}_target.png', _strip(row['targets']))
                cv2.imwrite(str(dump / f'{stem}_mask.png'), _strip([m.astype(np.uint8) * 255 for m in row['masks']]))
            if preview is None:             # the first frame's renders, as scored (refined or not)
                preview = preview_grid(row['targets'], row['renders'], row['held_renders'])
            for key in ('renders', 'held_renders', 'targets', 'masks'):
                row.pop(key)
            rows.append((frame.num_objects, row))
    return BagResult(frames[0].num_objects, rollouts, frames, rows, preview)


if __name__ == '__main__':
    sys.exit(main())
