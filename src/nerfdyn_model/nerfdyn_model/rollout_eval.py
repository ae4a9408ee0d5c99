"""Open-loop rollouts of the dynamics model on test bags (paper Fig. 4, 5 and 8).

From the t = 0 observation only, the model predicts the scene over the episode's recorded pusher
motions (the pusher's measured displacement between frames — what the robot reports on a real
cell). At every step: the center-of-mass error (cm, boxes only, vs the simulator's ground truth)
and the masked image error (MSE and PSNR over the dilated union masks of all views, prediction vs
I^t ∘ M_tot^t). Variants: the full model and the paper's three ablations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from nerfdyn_model.autoencoder import psnr
from nerfdyn_model.data import SceneFrame, target_and_mask
from nerfdyn_model.world_model import SceneState, WorldModel

# label → (shipped dynamics variant, inference overrides)
VARIANTS: dict[str, tuple[str, dict]] = {
    'full': ('full', {}),
    'A_once_dilated': ('full', {'adjacency': 'once'}),
    # A re-estimated at every message-passing step (the paper), its grids dilated as in training (ours)
    'A_dilated': ('full', {'inference_dilation': 1}),
    'A_dilated_pushed_only': ('full', {'inference_dilation': 1, 'pushed_only': True}),
    'no_quasi_static': ('full', {'quasi_static': False}),
    'pushed_only': ('full', {'pushed_only': True}),
    'dense_A': ('dense', {}),
}


@dataclass
class Rollout:
    """Per step t = 0..T: com_error_cm (T+1,), image_mse (T+1,), and the predicted states."""

    com_error_cm: np.ndarray
    image_mse: np.ndarray
    states: list[SceneState]


def pusher_actions(frames: list[SceneFrame], pusher_label: int) -> np.ndarray:
    """(T, 2) the pusher's measured xy displacement between consecutive frames (NaN rows where unseen)."""
    xy = []
    for f in frames:
        i = f.object_labels.index(pusher_label) if pusher_label in f.object_labels else None
        xy.append(f.gt_centers[i, :2] if i is not None else np.full(2, np.nan))
    xy = np.asarray(xy, np.float64)
    return np.diff(xy, axis=0).astype(np.float32)


@torch.no_grad()
def masked_image_mse(model: WorldModel, state: SceneState, frame: SceneFrame) -> float:
    """MSE over the dilated union masks of all views (prediction vs I ∘ M_tot), docs/design.md."""
    errors = []
    proj = torch.from_numpy(frame.projections)
    for v in range(frame.images.shape[0]):
        target, mask = target_and_mask(frame, v, model.cfg)
        rows, cols = np.nonzero(mask)
        if not len(rows):
            continue
        pixels = torch.from_numpy(np.stack([cols, rows], 1).astype(np.float32))
        rgb = model.ae.render_pixels(state.objects(), proj[v], pixels).rgb.numpy()
        errors.append(((rgb - target[rows, cols]) ** 2).reshape(-1))
    return float(np.concatenate(errors).mean()) if errors else float('nan')


def com_error_cm(state: SceneState, frame: SceneFrame, labels: list[int], pusher_label: int) -> float:
    """Mean over the boxes (pusher excluded) of ‖x_com − ground truth‖ in cm."""
    errs = []
    com = state.com.numpy()
    for i, k in enumerate(labels):
        if k == pusher_label or k not in frame.object_labels:
            continue
        gt = frame.gt_centers[frame.object_labels.index(k)]
        if np.all(np.isfinite(gt)):
            errs.append(np.linalg.norm(com[i] - gt) * 100.0)
    return float(np.mean(errs)) if errs else float('nan')


def rollout_episode(model: WorldModel, frames: list[SceneFrame], pusher_label: int, max_steps: int = 50,
                    image_every: int = 1) -> Rollout:
    """Predict from frames[0] over the recorded pusher motions; metrics against every later frame."""
    state = model.encode_frame(frames[0])
    labels = frames[0].object_labels
    actions = pusher_actions(frames, pusher_label)
    T = min(max_steps, len(actions))
    for t in range(T):
        if not np.all(np.isfinite(actions[t])):
            T = t
            break
    states = [state]
    for t in range(T):
        states.append(model.step(states[-1], actions[t]))
    com = np.array([com_error_cm(s, frames[t], labels, pusher_label) for t, s in enumerate(states)])
    img = np.array([masked_image_mse(model, s, frames[t]) if t % image_every == 0 else np.nan
                    for t, s in enumerate(states)])
    return Rollout(com, img, states)


def summarize_curves(curves: list[np.ndarray], steps: int, resamples: int = 2000, seed: int = 0) -> dict:
    """Mean, median, count and a bootstrap 95 % interval of the mean per step over episodes of different lengths.

    Few episodes reach the late steps (they end when a box leaves the workspace), so a late step's mean
    rests on a handful of them; ``ci95`` ([low, high], or None under two episodes) says how far it could
    move with another draw of episodes. The resampling is seeded: the same curves give the same interval."""
    rng = np.random.default_rng(seed)
    mean, median, count, ci95 = [], [], [], []
    for t in range(steps + 1):
        vals = np.array([c[t] for c in curves if len(c) > t and np.isfinite(c[t])], dtype=float)
        count.append(len(vals))
        mean.append(float(vals.mean()) if len(vals) else None)
        median.append(float(np.median(vals)) if len(vals) else None)
        if len(vals) >= 2:
            means = vals[rng.integers(0, len(vals), size=(resamples, len(vals)))].mean(axis=1)
            ci95.append([float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))])
        else:
            ci95.append(None)
    return {'mean': mean, 'median': median, 'episodes': count, 'ci95': ci95}


def weighted_mean(curve: dict, first: int, last: int) -> float | None:
    """The mean of ``summarize_curves``' per-step means over steps first..last, weighted by the episodes at
    each step: every (episode, step) pair counts once, so the late steps that few episodes reach weigh little."""
    pairs = [(m, n) for m, n in zip(curve['mean'][first:last + 1], curve['episodes'][first:last + 1], strict=True)
             if m is not None and n]
    total = sum(n for _, n in pairs)
    return sum(m * n for m, n in pairs) / total if total else None


def psnr_curve(mse_mean: list[float | None]) -> list[float | None]:
    return [psnr(m) if m is not None else None for m in mse_mean]


def plot_curves(summary: dict, key: str, ylabel: str, path, title: str) -> None:
    """One panel per object count, one line per variant (paper Fig. 4 / Fig. 8 style)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    counts = sorted(summary, key=int)
    fig, axes = plt.subplots(1, len(counts), figsize=(4.2 * len(counts), 3.4), squeeze=False)
    for ax, n in zip(axes[0], counts, strict=True):
        for variant, res in summary[n].items():
            ys = res[key]['mean']
            xs = [t for t, y in enumerate(ys) if y is not None]
            (line,) = ax.plot(xs, [ys[t] for t in xs], label=variant, lw=1.6)
            band = [t for t, b in enumerate(res[key].get('ci95') or []) if b is not None]
            if band:                                      # the 95 % interval of the mean over episodes
                ax.fill_between(band, [res[key]['ci95'][t][0] for t in band], [res[key]['ci95'][t][1] for t in band],
                                color=line.get_color(), alpha=0.12, lw=0)
        ax.set_title(f'{n} objects')
        ax.set_xlabel('prediction step')
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@torch.no_grad()
def prediction_strip(model: WorldModel, rollout: Rollout, frames: list[SceneFrame], view: int = 0,
                     steps: tuple[int, ...] = (0, 5, 10, 15, 20), scale: int = 3) -> np.ndarray:
    """BGR image: top row ground truth I ∘ M_tot, bottom row the prediction, at the given steps (Fig. 5)."""
    import cv2

    top, bottom = [], []
    H, W = frames[0].images.shape[1:3]
    for t in steps:
        if t >= len(rollout.states):
            break
        target, _ = target_and_mask(frames[t], view, model.cfg)
        pred = model.render(rollout.states[t], torch.from_numpy(frames[t].projections[view]), W, H).numpy()
        top.append(target)
        bottom.append(pred)
    grid = np.concatenate([np.concatenate(top, 1), np.concatenate(bottom, 1)], 0)
    grid = (np.clip(grid, 0, 1) * 255).astype(np.uint8)
    grid = cv2.resize(grid, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    return cv2.cvtColor(grid, cv2.COLOR_RGB2BGR)
