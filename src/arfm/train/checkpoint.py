"""Checkpoints: written atomically, resumed exactly, loaded for evaluation.

    OUT/train_config.json                   the run's configuration
    OUT/train_log.jsonl                     one line per logged step
    OUT/checkpoints/step_00000500/
        config.json, model.safetensors      the policy (its save_pretrained; config.json names
                                            its type, which load_policy dispatches on)
        ema.safetensors                     EMA weights, when the run keeps them
        train_config.json                   the run's configuration again (self-contained)
        training_state.pt                   optimiser state, step, RNG states, the objective's
                                            running state (lam auto), the dataset's fingerprint,
                                            the CPU thread count
    OUT/checkpoints/last                    the name of the newest complete checkpoint

A checkpoint is written into a temporary folder and renamed into place, and ``last`` is replaced
atomically after it: an interruption leaves the previous checkpoint intact and ``last`` pointing
to a complete one.

Loading runs no code from the files: weights are safetensors, and ``training_state.pt`` holds
tensors, numbers, strings and containers only, read with ``torch.load(weights_only=True)``
(files of earlier versions, which stored numpy's RNG state as an array, are read with numpy's
array reconstruction allowlisted, nothing else). The step of a checkpoint is its folder's name,
so planning (``arfm bench --dry_run``) reads no checkpoint file at all.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from pathlib import Path

import numpy as np
import torch

from arfm import config as cfg_io
from arfm.io import atomic_write_text
from arfm.train.config import TrainConfig
from arfm.train.policy import load_pretrained

CHECKPOINTS = "checkpoints"
CONFIG_FILE = "train_config.json"
LAST = "last"
TRAINING_STATE = "training_state.pt"
STEP_PREFIX = "step_"


def save_config(path: Path, config: TrainConfig) -> None:
    atomic_write_text(path, json.dumps(cfg_io.to_dict(config), indent=2) + "\n")


def load_config(path: Path) -> TrainConfig:
    return cfg_io.from_dict(TrainConfig, json.loads(Path(path).read_text()))


def save_checkpoint(
    out: Path,
    step: int,
    policy: torch.nn.Module,
    config: TrainConfig,
    optimizer: torch.optim.Optimizer,
    ema_state: dict[str, torch.Tensor] | None,
    objective_state: dict[str, torch.Tensor] | None = None,
    dataset_fingerprint: str | None = None,
    threads: int | None = None,
) -> Path:
    """Write OUT/checkpoints/step_<step> atomically and point ``last`` at it."""
    from safetensors.torch import save_file

    root = Path(out) / CHECKPOINTS
    root.mkdir(parents=True, exist_ok=True)
    name = f"{STEP_PREFIX}{step:08d}"
    final = root / name
    tmp = root / f".{name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    policy.save_pretrained(tmp)
    if ema_state is not None:
        save_file(
            {k: v.detach().cpu().contiguous() for k, v in ema_state.items()},
            str(tmp / "ema.safetensors"),
        )
    save_config(tmp / CONFIG_FILE, config)
    extra = {} if objective_state is None else {"objective": objective_state}
    if dataset_fingerprint is not None:  # lets a moved copy of the dataset resume the run
        extra["dataset_fingerprint"] = dataset_fingerprint
    if threads is not None:  # a resumed run computes with the same thread count
        extra["threads"] = threads
    torch.save(
        {
            "step": step,
            **extra,
            "optimizer": optimizer.state_dict(),
            "rng": {
                "torch": torch.get_rng_state(),
                "numpy": _numpy_rng_state(),
                "python": random.getstate(),
            },
        },
        tmp / TRAINING_STATE,
    )
    if final.exists():
        old = root / f".{name}.old-{os.getpid()}"
        os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old)
    else:
        os.replace(tmp, final)
    atomic_write_text(root / LAST, name + "\n")
    return final


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint folder from itself, a run's OUT folder, or OUT/checkpoints (newest one)."""
    path = Path(path)
    if (path / "model.safetensors").is_file():
        return path
    for root in (path / CHECKPOINTS, path):
        last = root / LAST
        if last.is_file():
            ckpt = root / last.read_text().strip()
            if (ckpt / "model.safetensors").is_file():
                return ckpt
    raise FileNotFoundError(
        f"no checkpoint at {path}: expected a folder with model.safetensors, or a run folder "
        f"with {CHECKPOINTS}/{LAST} (train with `arfm train --out {path}` first)"
    )


def load_policy(
    path: str | Path, device: str | torch.device = "cpu", prefer_ema: bool = True
) -> tuple[torch.nn.Module, TrainConfig | None]:
    """The trained policy (EMA weights when the run kept them) and its run configuration; the
    policy's class is the one its ``config.json`` names (pi0_mini, reinbot, a LeRobot policy).
    The configuration is None for a LeRobot folder that ``arfm train`` did not write."""
    from safetensors.torch import load_file

    ckpt = resolve_checkpoint(path)
    policy = load_pretrained(ckpt, device=device)
    if prefer_ema and (ckpt / "ema.safetensors").is_file():
        policy.load_state_dict(load_file(str(ckpt / "ema.safetensors")))
    return policy.to(device).eval(), _run_config(ckpt / CONFIG_FILE)


def _run_config(path: Path) -> TrainConfig | None:
    """arfm's run configuration at ``path``; None where there is none, or where the file is
    lerobot-train's own ``train_config.json`` (it has no ``preset`` and ``run`` sections)."""
    if not path.is_file():
        return None
    payload = json.loads(path.read_text())
    if not {"preset", "run"} <= payload.keys():
        return None
    return cfg_io.from_dict(TrainConfig, payload)


def checkpoint_step(ckpt: Path) -> int:
    """The step of a checkpoint folder, from its name (``step_00000500`` -> 500); no file is read."""
    name = Path(ckpt).name
    digits = name.removeprefix(STEP_PREFIX)
    if not name.startswith(STEP_PREFIX) or not digits.isdigit():
        raise ValueError(f"{ckpt} is not a checkpoint folder of arfm train (step_NNNNNNNN)")
    return int(digits)


def load_training_state(ckpt: Path) -> dict:
    """Optimiser state, step, RNG states (and the objective's state) of a checkpoint, loaded
    without executing anything from the file (see the module docstring)."""
    path = Path(ckpt) / TRAINING_STATE
    try:
        return torch.load(path, weights_only=True)
    except Exception as err:
        if "numpy" not in str(err):
            raise ValueError(f"{path} cannot be read safely: {err}") from err
    # Written before the RNG state was stored as a tensor: allow numpy arrays, nothing else.
    with torch.serialization.safe_globals(_NUMPY_ARRAY_GLOBALS):
        try:
            return torch.load(path, weights_only=True)
        except Exception as err:
            raise ValueError(f"{path} cannot be read safely: {err}") from err


_NUMPY_ARRAY_GLOBALS = [
    np._core.multiarray._reconstruct,
    np.ndarray,
    np.dtype,
    type(np.dtype(np.uint32)),
]


def _numpy_rng_state() -> dict:
    """numpy's global RNG state without numpy objects (a weights_only file holds tensors)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "name": name,
        "keys": torch.from_numpy(keys.astype(np.int64)),
        "pos": int(pos),
        "has_gauss": int(has_gauss),
        "cached_gaussian": float(cached),
    }


def restore_rng(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    saved = state["numpy"]
    if isinstance(saved, dict):
        keys = saved["keys"].numpy().astype(np.uint32)
        saved = (saved["name"], keys, saved["pos"], saved["has_gauss"], saved["cached_gaussian"])
    np.random.set_state(saved)
    random.setstate(state["python"])
