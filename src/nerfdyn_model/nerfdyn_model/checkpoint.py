"""Checkpoints: weights and config together, loaded without unpickling arbitrary objects."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import torch

from nerfdyn_model.autoencoder import CompositionalAutoencoder
from nerfdyn_model.config import AutoencoderConfig
from nerfdyn_model.dynamics import DynamicsConfig, PropagationNetwork

FORMAT = 'nerfdyn-autoencoder'
DYNAMICS_FORMAT = 'nerfdyn-dynamics'
VERSION = 1
PACKAGE_MODELS = Path(__file__).resolve().parent.parent / 'models'


class CheckpointError(RuntimeError):
    pass


def default_checkpoint() -> Path:
    """The shipped autoencoder: ``models/default/autoencoder.pt`` of the nerfdyn_model package."""
    candidates = [PACKAGE_MODELS / 'default' / 'autoencoder.pt']
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory('nerfdyn_model')) / 'models' / 'default' / 'autoencoder.pt')
    except (ImportError, LookupError, ValueError):
        pass
    for c in candidates:
        if c.is_file():
            return c
    raise CheckpointError(f'no shipped checkpoint found (looked in {", ".join(map(str, candidates))})')


def weights_digest(module: torch.nn.Module) -> str:
    """A digest of a model's weights (names, dtypes, shapes, values), not of the file that holds them.

    Two files with the same weights share it whatever else differs (a renamed config, another ``extra``),
    so it is what a dynamics model and a latent cache record of the autoencoder they were made with.
    """
    h = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        t = tensor.detach().cpu().contiguous()
        h.update(f'{name}:{t.dtype}:{tuple(t.shape)};'.encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b'')
    return h.hexdigest()[:16]


def pairing_mismatch(autoencoder: CompositionalAutoencoder, dynamics_extra: dict) -> str | None:
    """Why a dynamics model does not belong to ``autoencoder``, or None when it does (or cannot be told).

    Its latents only mean something to the encoder it was trained on; ``dynamics_extra`` (from
    ``load_dynamics``) records that encoder's ``weights_digest``. Older files without the record pass.
    """
    recorded = dynamics_extra.get('autoencoder_weights_sha256')
    if recorded is None:
        return None
    loaded = weights_digest(autoencoder)
    if recorded == loaded:
        return None
    return f'trained on another autoencoder (weights {recorded}, loaded {loaded}): its predictions may be meaningless'


def save_checkpoint(path: str | os.PathLike, model: CompositionalAutoencoder, extra: dict | None = None) -> Path:
    """Write atomically: weights, config and ``extra`` (plain numbers/strings only)."""
    payload = {'format': FORMAT, 'version': VERSION, 'config': model.cfg.to_dict(),
               'state_dict': {k: v.detach().cpu() for k, v in model.state_dict().items()}, 'extra': extra or {}}
    return torch_save_atomic(payload, path)


def torch_save_atomic(payload: object, path: str | os.PathLike) -> Path:
    """``torch.save`` through a temporary file and a rename: a run stopped halfway keeps the previous file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + '.tmp')
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def _read_payload(path: Path, fmt: str) -> dict:
    """The checkpoint dict, checked for format, version, config and tensor-only weights."""
    try:
        payload = torch.load(path, map_location='cpu', weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f'{path}: no such checkpoint') from None
    except Exception as exc:
        raise CheckpointError(f'{path}: not a loadable checkpoint ({type(exc).__name__}: {exc})') from None
    if not isinstance(payload, dict) or payload.get('format') != fmt:
        raise CheckpointError(f'{path}: not a {fmt} checkpoint')
    if payload.get('version') != VERSION:
        raise CheckpointError(f'{path}: checkpoint version {payload.get("version")}, this nerfdyn reads {VERSION}')
    if not isinstance(payload.get('config'), dict) or not isinstance(payload.get('state_dict'), dict):
        raise CheckpointError(f'{path}: checkpoint without a config or state_dict')
    not_tensors = sorted(k for k, v in payload['state_dict'].items() if not isinstance(v, torch.Tensor))
    if not_tensors:
        raise CheckpointError(f'{path}: weights that are not tensors: {not_tensors[:5]}')
    return payload


def _load_weights(path: Path, model: torch.nn.Module, state: dict, name: str, grow: bool = False) -> None:
    """Load ``state`` into ``model``, naming missing, unexpected and mis-shaped weights on failure.

    ``grow``: the model may be a larger config of the checkpoint's: weights it lacks keep their fresh
    initialisation, and a tensor larger in some dimensions gets the checkpoint's values in its leading block
    and zeros elsewhere (a new input's weight columns start at 0, so the grown model starts as the old one).
    """
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = {k: (tuple(state[k].shape), tuple(own[k].shape)) for k in set(own) & set(state)
              if state[k].shape != own[k].shape}
    widened = {k for k, (old, new) in shapes.items()
               if grow and len(old) == len(new) and all(o <= n for o, n in zip(old, new, strict=True))}
    if (missing and not grow) or unexpected or set(shapes) - widened:
        raise CheckpointError(f'{path}: weights do not match config {name!r}: missing {missing[:5]}, '
                              f'unexpected {unexpected[:5]}, shape (checkpoint, model) {shapes}')
    merged = dict(own) if grow else {}
    for k, v in state.items():
        if k in widened:
            block, v = v, torch.zeros_like(own[k])
            v[tuple(slice(0, d) for d in block.shape)] = block
        merged[k] = v
    model.load_state_dict(merged)


def _config_diff(cfg, expect) -> dict:
    return {k: (v, getattr(expect, k)) for k, v in cfg.to_dict().items() if v != expect.to_dict()[k]}


def load_checkpoint(path: str | os.PathLike, expect: AutoencoderConfig | None = None,
                    map_location='cpu', grow: bool = False, **overrides) -> tuple[CompositionalAutoencoder, dict]:
    """Load an autoencoder checkpoint (``torch.load(weights_only=True)``: no arbitrary code).

    ``overrides`` change config fields that keep the weights' shapes, e.g. ``bf16=False`` (the
    precision a checkpoint was trained in is not the one every CPU should run it in); with ``grow`` they
    may also add weights (e.g. ``image_features=16``), which start so that the model is the checkpoint's.

    Raises:
        CheckpointError naming the file and the mismatch: not a nerfdyn checkpoint, unknown config
        fields, a config other than ``expect``, or weights whose names or shapes disagree with the config.
    """
    path = Path(path)
    payload = _read_payload(path, FORMAT)
    try:
        cfg = AutoencoderConfig.from_dict({**payload['config'], **overrides})
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f'{path}: bad config: {exc}') from None
    if expect is not None and cfg != expect:
        raise CheckpointError(f'{path}: config differs from the expected one (checkpoint, expected): '
                              f'{_config_diff(cfg, expect)}')
    model = CompositionalAutoencoder(cfg)
    _load_weights(path, model, payload['state_dict'], cfg.name, grow=grow)
    return model.to(map_location), payload.get('extra', {})


def save_dynamics(path: str | os.PathLike, net: PropagationNetwork, extra: dict | None = None) -> Path:
    """Write a dynamics checkpoint atomically (``extra`` records the autoencoder it was trained on)."""
    payload = {'format': DYNAMICS_FORMAT, 'version': VERSION, 'config': net.cfg.to_dict(),
               'state_dict': {k: v.detach().cpu() for k, v in net.state_dict().items()}, 'extra': extra or {}}
    return torch_save_atomic(payload, path)


def load_dynamics(path: str | os.PathLike, **overrides) -> tuple[PropagationNetwork, dict]:
    """Load a dynamics checkpoint; ``overrides`` change inference switches (e.g. ``adjacency='once'``)."""
    path = Path(path)
    payload = _read_payload(path, DYNAMICS_FORMAT)
    try:
        cfg = DynamicsConfig.from_dict({**payload['config'], **overrides})
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f'{path}: bad dynamics config: {exc}') from None
    net = PropagationNetwork(cfg)
    _load_weights(path, net, payload['state_dict'], cfg.name)
    return net, payload.get('extra', {})


def default_dynamics_checkpoint(variant: str = 'full') -> Path:
    """The shipped dynamics model ``models/default/dynamics_<variant>.pt`` ('full' or 'dense')."""
    return default_checkpoint().with_name(f'dynamics_{variant}.pt')
