"""``datagen``: the paper's random-push heuristic, one rosbag2 MCAP bag per episode.

Heuristic (paper, "Experiments - Simulation"): pick a random object and push toward its center in
2 cm steps with Gaussian noise on the direction; when the next step would leave the workspace, pick
a new target object; end the episode when an object leaves the workspace (or after ``max_steps``).
The heuristic reads object positions from the simulator, as the paper's data collection did; the
bags it writes carry the same topics as a live recording of ``sim_node``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import os
import shutil
import signal
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from nerfdyn_common.bag import PARTIAL_DIR, BagWriter
from nerfdyn_common.calibration import calibration_dict
from nerfdyn_common.clean_stop import stops_cleanly, write_text_atomic
from nerfdyn_common.commands import CommandLimits, validate_command
from nerfdyn_common.dataset import read_sidecar
from nerfdyn_common.messages import cell_topics
from nerfdyn_sim.cameras import RigConfig
from nerfdyn_sim.cell import CellConfig, PushingCell
from nerfdyn_sim.cell_messages import (
    camera_messages,
    command_message,
    ground_truth_messages,
    palette_object_table,
    scene_message,
)

EPOCH_NS = 1_700_000_000 * 1_000_000_000   # fixed start time: same seed, same bag bytes
EPISODE_SPACING_NS = 3600 * 1_000_000_000


@dataclass(frozen=True)
class DatagenConfig:
    out: str
    num_objects: int = 4
    episodes: int = 10
    seed: int = 0
    first_episode: int = 0
    width: int = 64
    height: int = 64
    show_panda: bool = False
    max_steps: int = 50
    direction_noise: float = 0.3   # std of the Gaussian added to the unit push direction
    frame_period_s: float = 0.25   # bag time between two frames (a command sits halfway)
    workers: int = 1


@dataclass
class EpisodeResult:
    index: int
    path: str
    frames: int
    ended_by: str   # 'object_left_workspace', 'max_steps' or 'stuck'


def episode_seed(seed: int, index: int) -> int:
    """Independent, reproducible seed of episode ``index`` of a data set seeded with ``seed``."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def heuristic_push(rng: np.random.Generator, pusher: np.ndarray, objects_xy: np.ndarray, target: int,
                   limits: CommandLimits, noise: float) -> tuple[np.ndarray | None, int]:
    """One step of the paper's data-collection heuristic.

    Args:
        pusher: (3,) the pusher's current commanded position.
        objects_xy: (N, 2) object positions; ``target`` indexes the object being pushed toward.
    Returns:
        the next command (``None`` if no valid step was found) and the (possibly new) target.
    """
    for _attempt in range(20):
        if target < 0 or len(objects_xy) == 0:
            break
        direction = objects_xy[target] - pusher[:2]
        direction /= max(np.linalg.norm(direction), 1e-9)
        direction += rng.normal(0.0, noise, size=2)
        direction /= max(np.linalg.norm(direction), 1e-9)
        candidate = np.array(pusher, dtype=np.float64)
        candidate[:2] += limits.max_step * direction
        if validate_command(candidate, pusher, limits) is None:
            return candidate, target
        target = int(rng.integers(len(objects_xy)))   # the push would leave X: new target
    return None, target


def _write_frame(bag: BagWriter, cell: PushingCell, stamp_ns: int) -> None:
    for topic, data in camera_messages(cell, cell.render(), stamp_ns) + ground_truth_messages(cell, stamp_ns):
        bag.write(topic, stamp_ns, data)


def run_episode(cell: PushingCell, cfg: DatagenConfig, index: int) -> EpisodeResult:
    """Sample a scene, push it around and write the episode's bag. Deterministic in (seed, index).

    The bag is written in ``out/.partial/`` and moved to ``out/`` when complete: a stopped run leaves no
    episode that looks whole and is not."""
    seed = episode_seed(cfg.seed, index)
    rng = np.random.default_rng(seed)
    scene = cell.reset(seed, cfg.num_objects)
    path = episode_path(cfg.out, index, partial=True)
    if path.exists():   # left by a run that was killed: start the episode again
        shutil.rmtree(path)
    path.parent.mkdir(exist_ok=True)
    sidecar = {
        'source': 'datagen',
        'episode': index,
        'seed': seed,
        'datagen': asdict(cfg),
        'calibration': calibration_dict(cell.cameras),
        'object_table': palette_object_table(),
    }
    half_period = int(cfg.frame_period_s * 1e9) // 2
    stamp = EPOCH_NS + index * EPISODE_SPACING_NS
    limits = cell.config.limits()
    frames, ended_by = 1, 'max_steps'
    with BagWriter(path, cell_topics([c.name for c in cell.cameras]), sidecar) as bag:
        topic, data = scene_message(scene, stamp)
        bag.write(topic, stamp, data)
        _write_frame(bag, cell, stamp)
        target = int(rng.integers(cfg.num_objects)) if cfg.num_objects else -1
        for _ in range(cfg.max_steps):
            command, target = heuristic_push(rng, cell.pusher_target, cell.object_poses()[:, :2], target, limits,
                                             cfg.direction_noise)
            if command is None:
                ended_by = 'stuck'
                break
            stamp += half_period
            topic, data = command_message(command, stamp)
            bag.write(topic, stamp, data)
            cell.command_pusher(command)
            stamp += half_period
            _write_frame(bag, cell, stamp)
            frames += 1
            if cell.objects_outside_workspace():
                ended_by = 'object_left_workspace'
                break
    done = path.rename(episode_path(cfg.out, index))
    return EpisodeResult(index, str(done), frames, ended_by)


def episode_path(out: str | os.PathLike, index: int, partial: bool = False) -> Path:
    """``out/episode_XXXXX`` (``out/.partial/episode_XXXXX`` while it is written)."""
    return Path(out) / (PARTIAL_DIR if partial else '') / f'episode_{index:05d}'


_WORKER_CELL: PushingCell | None = None
_WORKER_CFG: DatagenConfig | None = None


def _worker_init(cfg: DatagenConfig) -> None:
    global _WORKER_CELL, _WORKER_CFG  # one cell per worker process, reused across its episodes
    # Ctrl-C reaches the whole process group: the parent stops the pool (SIGTERM, the default action here)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _WORKER_CFG = cfg
    _WORKER_CELL = make_cell(cfg)


def _worker_run(index: int) -> EpisodeResult:
    return run_episode(_WORKER_CELL, _WORKER_CFG, index)


def make_cell(cfg: DatagenConfig) -> PushingCell:
    return PushingCell(CellConfig(show_panda=cfg.show_panda), RigConfig(width=cfg.width, height=cfg.height))


# the settings an episode's bag depends on besides its index (not where it goes, how many, or how fast)
EPISODE_SETTINGS = ('seed', 'num_objects', 'width', 'height', 'show_panda', 'max_steps', 'direction_noise',
                    'frame_period_s')


def _check_kept_episode(path: Path, cfg: DatagenConfig) -> None:
    """``ValueError`` unless the complete episode at ``path`` was generated with ``cfg``'s settings (its
    sidecar records them): a resumed set must be what one run would have made."""
    recorded = read_sidecar(path).get('datagen')
    if not isinstance(recorded, dict):
        raise ValueError(f'{path} records no datagen settings (not made by datagen?); --resume keeps only '
                         'episodes made by datagen with the same settings')
    wanted = asdict(cfg)
    differ = [f'{k} {recorded.get(k)!r} (now {wanted[k]!r})' for k in EPISODE_SETTINGS if recorded.get(k) != wanted[k]]
    if differ:
        raise ValueError(f'{path} was generated with other settings: {", ".join(differ)}; resume with those '
                         'settings or choose another --out')


def generate(cfg: DatagenConfig, progress: bool = True, resume: bool = False) -> dict:
    """Generate ``cfg.episodes`` episodes into ``cfg.out``; returns (and writes) a summary of those generated.

    ``resume``: the episodes already complete in ``cfg.out`` are kept and only the missing ones generated (the
    same bags as one uninterrupted run: an episode depends only on the seed and its index); a kept episode made
    with other settings (``EPISODE_SETTINGS``, from its sidecar) is a ``ValueError``. A stop (Ctrl-C)
    keeps the finished episodes and removes the unfinished ones.
    """
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    indices = range(cfg.first_episode, cfg.first_episode + cfg.episodes)
    existing = [i for i in indices if episode_path(out, i).exists()]
    if existing and not resume:
        raise FileExistsError(f'{out} already holds episode_{existing[0]:05d}; choose another --out or '
                              f'--first-episode, or --resume to generate only the missing episodes')
    for i in existing:
        _check_kept_episode(episode_path(out, i), cfg)
    kept = set(existing)
    todo = [i for i in indices if i not in kept]
    t0 = time.perf_counter()
    bar = tqdm(total=len(todo), unit='ep', disable=not progress, desc=f'datagen {cfg.num_objects} obj')
    results: list[EpisodeResult] = []
    try:
        if cfg.workers <= 1 or len(todo) <= 1:
            cell = make_cell(cfg)
            try:
                for i in todo:
                    results.append(run_episode(cell, cfg, i))
                    bar.update()
            finally:
                cell.close()
        else:
            with mp.get_context('fork').Pool(min(cfg.workers, len(todo)), _worker_init, (cfg,)) as pool:
                for r in pool.imap_unordered(_worker_run, todo, chunksize=4):
                    results.append(r)
                    bar.update()
    except KeyboardInterrupt:
        bar.close()
        unfinished = [p for i in todo if (p := episode_path(out, i, partial=True)).exists()]
        for p in unfinished:
            shutil.rmtree(p, ignore_errors=True)
        complete = sum(episode_path(out, i).exists() for i in indices)
        print(f'datagen: stopped; {complete} of {cfg.episodes} episodes complete in {out}, {len(unfinished)} '
              f'unfinished removed (the same command with --resume generates the rest)', file=sys.stderr, flush=True)
        raise
    finally:
        with contextlib.suppress(OSError):   # empty now, unless another run writes into the same set
            (out / PARTIAL_DIR).rmdir()
    bar.close()
    seconds = time.perf_counter() - t0
    results.sort(key=lambda r: r.index)
    frames = [r.frames for r in results]
    summary = {
        'config': asdict(cfg),
        'episodes': len(results),
        'kept_from_before': len(existing),
        'frames': int(sum(frames)),
        'mean_frames_per_episode': float(np.mean(frames)) if frames else 0.0,
        'ended_by': {k: sum(r.ended_by == k for r in results) for k in ('object_left_workspace', 'max_steps', 'stuck')},
        'seconds': seconds,
        'episodes_per_minute': 60.0 * len(results) / seconds if seconds > 0 else 0.0,
        'machine': {'cpu_count': os.cpu_count()},
    }
    name = f'datagen_{todo[0] if todo else cfg.first_episode:05d}.json'
    write_text_atomic(out / name, json.dumps(summary, indent=2))
    return summary


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='datagen', description='Generate random-push episodes (paper heuristic) as rosbag2 MCAP bags, '
                                    'one bag directory per episode.')
    p.add_argument('--out', required=True, help='output directory (episode_XXXXX/ bags are created in it)')
    p.add_argument('--objects', type=int, default=4, help='boxes per scene besides the pusher (default 4)')
    p.add_argument('--episodes', type=int, default=10, help='number of episodes (default 10)')
    p.add_argument('--seed', type=int, default=0, help='data set seed; same seed, same bags (default 0)')
    p.add_argument('--first-episode', type=int, default=0, help='index of the first episode (to extend a set)')
    p.add_argument('--width', type=int, default=64, help='image width in pixels (default 64)')
    p.add_argument('--height', type=int, default=64, help='image height in pixels (default 64)')
    p.add_argument('--show-panda', action='store_true', help='render the Franka Panda holding the pusher')
    p.add_argument('--max-steps', type=int, default=50, help='longest episode in pushes (default 50)')
    p.add_argument('--direction-noise', type=float, default=0.3, help='std of the push-direction noise')
    p.add_argument('--workers', type=int, default=os.cpu_count() or 1,
                   help='parallel worker processes (default: all cores)')
    p.add_argument('--resume', action='store_true',
                   help='keep the episodes already complete in --out and generate only the missing ones '
                        '(after a stopped run: the same bags as one run)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    return p


@stops_cleanly('datagen')
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    for name, value, lo in (('--episodes', args.episodes, 1), ('--width', args.width, 8),
                            ('--height', args.height, 8), ('--max-steps', args.max_steps, 1),
                            ('--workers', args.workers, 1), ('--objects', args.objects, 0)):
        if value < lo:
            print(f'datagen: {name} must be >= {lo}, got {value}', file=sys.stderr)
            return 2
    cfg = DatagenConfig(out=args.out, num_objects=args.objects, episodes=args.episodes, seed=args.seed,
                        first_episode=args.first_episode, width=args.width, height=args.height,
                        show_panda=args.show_panda, max_steps=args.max_steps,
                        direction_noise=args.direction_noise, workers=min(args.workers, args.episodes))
    try:
        s = generate(cfg, progress=not args.quiet, resume=args.resume)
    except (ValueError, FileExistsError, RuntimeError) as exc:
        print(f'datagen: {exc}', file=sys.stderr)
        return 1
    print(f'datagen: {s["episodes"]} episodes, {s["frames"]} frames '
          f'({s["mean_frames_per_episode"]:.1f}/episode) in {s["seconds"]:.1f} s = '
          f'{s["episodes_per_minute"]:.0f} episodes/min -> {cfg.out}'
          + (f' ({s["kept_from_before"]} complete from before kept)' if s['kept_from_before'] else ''))
    return 0


if __name__ == '__main__':
    sys.exit(main())
