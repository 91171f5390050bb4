"""Checkpoints: written atomically in LeRobot's layout, resumed exactly, loaded for evaluation.

    OUT/train_config.json                   the run's configuration
    OUT/train_log.jsonl                     one line per logged step
    OUT/checkpoints/000500/                 one per saved step, named f"{step:06d}" as lerobot-train
        pretrained_model/                   names them (a step above 999999 takes more digits)
            config.json, model.safetensors  the policy (its save_pretrained; config.json names its
                                            type, which load_policy dispatches on); LeRobot
                                            policies add their processors and arfm_lerobot.json
            train_config.json               the run's configuration again (self-contained)
        training_state/
            training_state.pt               optimiser state, step, RNG states, the objective's
                                            running state (lam auto), the dataset's fingerprint,
                                            the CPU thread count
            training_step.json              the step, under LeRobot's name for it
            training_weights.safetensors    the weights being trained, when the run keeps an EMA
    OUT/checkpoints/last -> 000500          a relative symbolic link to the newest complete one

**Which weights ``pretrained_model`` holds.** The weights arfm evaluates with: with
``--optim.ema_decay`` those are the EMA weights, so ``model.safetensors`` holds the EMA and any
LeRobot loader (``PI0Policy.from_pretrained``, ``lerobot-eval --policy.path``) gets what ``arfm
eval`` measures; the raw weights, which the optimiser state belongs to, are kept for ``--resume``
in ``training_state/training_weights.safetensors``. Without an EMA there is one set of weights
and no second file.

A checkpoint is written into a hidden temporary folder and renamed into place; ``last`` is then
replaced atomically (a new link under a temporary name renamed onto it): an interruption leaves
the previous checkpoint intact and ``last`` pointing to a complete one. Readers accept only a
``last`` that names a folder inside the same ``checkpoints`` folder, and resolve it once, so a
run that saves meanwhile cannot mix two checkpoints under a reader.

Loading runs no code from the files: weights are safetensors, and ``training_state.pt`` holds
tensors, numbers, strings and containers only, read with ``torch.load(weights_only=True)``
(files of earlier versions, which stored numpy's RNG state as an array, are read with numpy's
array reconstruction allowlisted, nothing else). The step of a checkpoint is its folder's name,
so planning (``arfm bench --dry_run``) reads no checkpoint file at all.

**The earlier layout** (``checkpoints/step_00000500/`` holding the weights, ``ema.safetensors``
and ``training_state.pt`` side by side, ``last`` a text file naming it) is still read for
evaluation and for ``--run.init_from`` (its EMA weights, as before); ``--resume`` of such a run is
refused with what to do (train it again in a new ``--out``).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import random
import shutil
from pathlib import Path

import numpy as np
import torch

from arfm import config as cfg_io
from arfm.io import atomic_write_text, pid_alive, read_json_object
from arfm.policies.weights import load_into
from arfm.train.config import TrainConfig
from arfm.train.policy import load_pretrained

# LeRobot's names (lerobot.utils.constants; a test checks that they agree).
CHECKPOINTS = "checkpoints"
LAST = "last"
PRETRAINED = "pretrained_model"
STATE_DIR = "training_state"
TRAINING_STEP = "training_step.json"
# arfm's own.
CONFIG_FILE = "train_config.json"
TRAINING_STATE = "training_state.pt"
TRAINING_WEIGHTS = "training_weights.safetensors"
EMA_FLOAT32 = "ema_float32.safetensors"
"""The EMA of a 16-bit model's weights at the precision it is kept in (the pretrained folder
holds it rounded to the weights' dtype); written only for such a model."""
WEIGHTS = "model.safetensors"
# The earlier layout.
OLD_PREFIX = "step_"
OLD_EMA = "ema.safetensors"


class OldLayoutError(ValueError):
    """A run folder written in the earlier checkpoint layout, which --resume does not continue."""


def step_name(step: int) -> str:
    """The folder name of the checkpoint of ``step``, as lerobot-train writes it."""
    return f"{step:06d}"


def save_config(path: Path, config: TrainConfig) -> None:
    atomic_write_text(path, json.dumps(cfg_io.to_dict(config), indent=2) + "\n")


def load_config(path: Path) -> TrainConfig:
    """A saved run configuration; ValueError naming the file when it is not one (a field this
    version does not have, a bad value)."""
    data = read_json_object(path)  # a damaged file is named as such
    try:
        return cfg_io.from_dict(TrainConfig, data)
    except ValueError as err:
        raise ValueError(
            f"{path}: {err} (a configuration of another arfm version: see CHANGELOG.md for "
            "renamed fields)"
        ) from None


@contextlib.contextmanager
def _holding(module: torch.nn.Module, state: dict[str, torch.Tensor]):
    """While active, ``module`` holds the weights ``state``; its own come back afterwards,
    bit for bit, in the same tensors (the optimiser keeps pointing at them)."""
    own = {k: v.detach().to("cpu", copy=True) for k, v in module.state_dict().items()}
    module.load_state_dict(state)
    try:
        yield
    finally:
        module.load_state_dict(own)


class CheckpointWriteError(OSError):
    """A checkpoint could not be written (most often: the disk is full); the message names the
    folder and the space it needs, and no partial folder is left behind."""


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
    processes: int | None = None,
) -> Path:
    """Write OUT/checkpoints/<step> atomically and point ``last`` at it; returns its folder.

    The folder is written under a temporary name and renamed into place; a failed write (a full
    disk: PyTorch's C++ writer reports it as ``basic_ios::clear``) removes the temporary folder
    and raises :class:`CheckpointWriteError`. Temporary folders of processes that died while
    saving are cleared first."""
    root = Path(out) / CHECKPOINTS
    root.mkdir(parents=True, exist_ok=True)
    clear_stale(root)
    name = step_name(step)
    final = root / name
    tmp = root / f".{name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        _write_checkpoint(
            tmp, step, policy, config, optimizer, ema_state, objective_state,
            dataset_fingerprint, threads, processes,
        )  # fmt: skip
    except BaseException as err:
        from safetensors import SafetensorError

        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(err, (OSError, RuntimeError, SafetensorError)):
            raise _write_error(root, policy, optimizer, ema_state, err) from err
        raise
    if final.exists():
        old = root / f".{name}.old-{os.getpid()}"
        os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old)
    else:
        os.replace(tmp, final)
    _point_last(root, name)
    return final


def _write_checkpoint(
    tmp, step, policy, config, optimizer, ema_state, objective_state, dataset_fingerprint, threads,
    processes,
) -> None:  # fmt: skip
    from safetensors.torch import save_model

    state_dir = tmp / STATE_DIR
    state_dir.mkdir(parents=True)
    if ema_state is None:
        policy.save_pretrained(tmp / PRETRAINED)
    else:
        save_model(policy, str(state_dir / TRAINING_WEIGHTS))
        with _holding(policy, ema_state):
            policy.save_pretrained(tmp / PRETRAINED)
        own = policy.state_dict()
        wider = {k: v.detach().cpu() for k, v in ema_state.items() if v.dtype != own[k].dtype}
        if wider:
            from safetensors.torch import save_file

            save_file(wider, str(state_dir / EMA_FLOAT32))
    save_config(tmp / PRETRAINED / CONFIG_FILE, config)
    extra = {} if objective_state is None else {"objective": objective_state}
    if dataset_fingerprint is not None:  # lets a moved copy of the dataset resume the run
        extra["dataset_fingerprint"] = dataset_fingerprint
    if threads is not None:  # a resumed run computes with the same thread count
        extra["threads"] = threads
    if processes is not None:  # and with the same number of processes (ResumePoint)
        extra["processes"] = processes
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
        state_dir / TRAINING_STATE,
    )
    (state_dir / TRAINING_STEP).write_text(json.dumps({"step": step}, indent=4) + "\n")


def checkpoint_bytes(
    policy: torch.nn.Module, optimizer: torch.optim.Optimizer, ema: dict | None
) -> int:
    """About what one checkpoint takes on disk: the weights (twice with an EMA) and the
    optimiser's state."""

    def size(tensors) -> int:
        return sum(t.numel() * t.element_size() for t in tensors if torch.is_tensor(t))

    weights = size(policy.state_dict().values())
    moments = size(v for state in optimizer.state.values() for v in state.values())
    return weights * (2 if ema is not None else 1) + moments


def _write_error(root, policy, optimizer, ema, err) -> CheckpointWriteError:
    need = checkpoint_bytes(policy, optimizer, ema)
    free = shutil.disk_usage(root).free
    mb = 1 << 20
    if free < 2 * need or getattr(err, "errno", None) in (errno.ENOSPC, errno.EDQUOT):
        return CheckpointWriteError(
            f"no space to save a checkpoint in {root}: it needs about {need / mb:.1f} MB, "
            f"{free / mb:.1f} MB are free; free some space (older checkpoints there can go) "
            "and continue with --resume from the last one written"
        )
    return CheckpointWriteError(f"the checkpoint could not be written in {root}: {err}")


def clear_stale(root: Path) -> None:
    """Remove the temporary folders (``.<step>.tmp-<pid>``) that processes which are no longer
    running left in ``root``; a checkpoint set aside for replacement (``.<step>.old-<pid>``) by
    one of them goes back to its name if nothing replaced it."""
    for entry in root.glob(".*-*"):
        stem, _, pid = entry.name.rpartition("-")
        kind = stem.rpartition(".")[2]
        if kind not in ("tmp", "old") or not pid.isdigit() or pid_alive(int(pid)):
            continue
        name = stem[1:].rpartition(".")[0]
        if kind == "old" and entry.is_dir() and not os.path.lexists(root / name):
            os.replace(entry, root / name)
        elif entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)


def _point_last(root: Path, name: str) -> None:
    """Make ``root/last`` a relative link to ``name``, replacing the old one in one rename."""
    tmp = root / f".{LAST}.tmp-{os.getpid()}"
    tmp.unlink(missing_ok=True)
    os.symlink(name, tmp)
    os.replace(tmp, root / LAST)


def has_last(root: Path) -> bool:
    """Whether ``root`` (a ``checkpoints`` folder) has a ``last`` entry, even a broken one."""
    return os.path.lexists(Path(root) / LAST)


def _follow_last(root: Path) -> Path | None:
    """The checkpoint folder ``root/last`` names (a link, or the earlier text file), or None
    without one; ValueError when it names anything but a folder beside it."""
    last = root / LAST
    if last.is_symlink():
        target = os.readlink(last)
    elif last.is_file():
        target = last.read_text().strip()
    else:
        return None
    seps = {os.sep, os.altsep} - {None}
    if not target or target in (".", "..") or any(s in target for s in seps):
        raise ValueError(
            f"{last} points to {target!r}, not to a checkpoint beside it: arfm reads only "
            f"checkpoints inside the run ({root}); remove the link and point it to one of them"
        )
    return root / target


def _without_last(path: Path) -> Path:
    """``path`` with a ``checkpoints/last`` link in its last two parts replaced by the folder it
    names, so that what is read stays one checkpoint while a run saves the next one."""
    if path.name == LAST and path.is_symlink():
        return _follow_last(path.parent) or path
    if path.parent.name == LAST and path.parent.is_symlink():
        target = _follow_last(path.parent.parent)
        return target / path.name if target is not None else path
    return path


def resolve_checkpoint(path: str | Path) -> Path:
    """The folder a checkpoint's policy loads from (its ``pretrained_model``), given that folder,
    a checkpoint folder (``checkpoints/NNNNNN``), a run's OUT folder or its ``checkpoints``
    folder (the newest checkpoint, ``last``); also a plain pretrained folder, a lerobot-train run
    and checkpoints of the earlier layout."""
    path = _without_last(Path(path))
    for folder in (path, path / PRETRAINED):
        if (folder / WEIGHTS).is_file():
            return folder
    for root in (path / CHECKPOINTS, path):
        ckpt = _follow_last(root)
        if ckpt is None:
            continue
        for folder in (ckpt / PRETRAINED, ckpt):
            if (folder / WEIGHTS).is_file():
                return folder
        raise FileNotFoundError(f"{root / LAST} names {ckpt.name}, which holds no {WEIGHTS}")
    raise FileNotFoundError(
        f"no checkpoint at {path}: expected a folder with {WEIGHTS} (a checkpoint's "
        f"{PRETRAINED}), a checkpoint folder, or a run folder with {CHECKPOINTS}/{LAST} (train "
        f"with `arfm train --out {path}` first)"
    )


def checkpoint_at(run: str | Path, step: int) -> Path:
    """The pretrained folder of the checkpoint of ``step`` in the run folder ``run`` (either
    layout); FileNotFoundError when the run saved none at that step."""
    root = Path(run) / CHECKPOINTS
    for folder in (root / step_name(step) / PRETRAINED, root / f"{OLD_PREFIX}{step:08d}"):
        if (folder / WEIGHTS).is_file():
            return folder
    raise FileNotFoundError(f"{run} holds no checkpoint of step {step} (in {root})")


def is_old_layout(ckpt: Path) -> bool:
    """Whether the pretrained folder ``ckpt`` is a checkpoint of the earlier layout."""
    return (Path(ckpt) / TRAINING_STATE).is_file() or Path(ckpt).name.startswith(OLD_PREFIX)


def checkpoint_step(ckpt: str | Path) -> int:
    """The step of a checkpoint from its folder's name, given the checkpoint folder
    (``000500``), its ``pretrained_model`` or ``training_state``, ``last``, or a folder of the
    earlier layout (``step_00000500``); no file is read."""
    path = Path(ckpt)
    if path.name in (PRETRAINED, STATE_DIR):
        path = path.parent
    path = _without_last(path)
    digits = path.name.removeprefix(OLD_PREFIX)
    if not (digits.isascii() and digits.isdigit()):
        raise ValueError(
            f"{ckpt} is not a checkpoint folder of arfm train or lerobot-train "
            f"({CHECKPOINTS}/NNNNNN/{PRETRAINED})"
        )
    return int(digits)


def _state_dir(ckpt: Path) -> Path:
    """The folder holding the training state of a checkpoint (either layout), given its
    pretrained folder or the checkpoint folder."""
    ckpt = Path(ckpt)
    if (ckpt / TRAINING_STATE).is_file():  # the earlier layout: beside the weights
        return ckpt
    if ckpt.name == PRETRAINED:
        ckpt = ckpt.parent
    return ckpt / STATE_DIR


def load_policy(
    path: str | Path, device: str | torch.device = "cpu", prefer_ema: bool = True
) -> tuple[torch.nn.Module, TrainConfig | None]:
    """The trained policy and its run configuration; the policy's class is the one its
    ``config.json`` names (pi0_mini, reinbot, a LeRobot policy). Its weights are the EMA's when
    the run kept one (``prefer_ema``; False: the raw weights being trained). The configuration is
    None for a LeRobot folder that ``arfm train`` did not write."""
    ckpt = resolve_checkpoint(path)
    policy = load_pretrained(ckpt, device=device)
    if (ckpt / OLD_EMA).is_file():  # the earlier layout kept the raw weights as the model's
        if prefer_ema:
            load_into(policy, ckpt / OLD_EMA)
    elif not prefer_ema and (_state_dir(ckpt) / TRAINING_WEIGHTS).is_file():
        load_training_weights(policy, ckpt)
    return policy.to(device).eval(), _run_config(ckpt / CONFIG_FILE)


def load_float32_ema(ckpt: Path) -> dict[str, torch.Tensor]:
    """The EMA averages a checkpoint keeps wider than its weights (empty: none)."""
    path = _state_dir(ckpt) / EMA_FLOAT32
    if not path.is_file():
        return {}
    from safetensors.torch import load_file

    return load_file(str(path))


def load_training_weights(policy: torch.nn.Module, ckpt: Path) -> None:
    """Load the raw weights of a run that keeps an EMA into ``policy`` (in place)."""
    path = _state_dir(ckpt) / TRAINING_WEIGHTS
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: the run keeps an EMA, and its checkpoints keep the weights being "
            "trained there"
        )
    load_into(policy, path)


def _run_config(path: Path) -> TrainConfig | None:
    """arfm's run configuration at ``path``; None where there is none, or where the file is
    lerobot-train's own ``train_config.json`` (it has no ``preset`` and ``run`` sections)."""
    if not path.is_file():
        return None
    payload = read_json_object(path)
    if not {"preset", "run"} <= payload.keys():
        return None
    return cfg_io.from_dict(TrainConfig, payload)


def load_training_state(ckpt: Path) -> dict:
    """Optimiser state, step, RNG states (and the objective's state) of a checkpoint (its
    pretrained folder or the checkpoint folder), loaded without executing anything from the
    file (see the module docstring)."""
    path = _state_dir(ckpt) / TRAINING_STATE
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: {ckpt} holds weights only (it can be evaluated or fine-tuned "
            "from, not resumed)"
        )
    # On the CPU: every process of a run on several GPUs reads the state rank 0 saved, whose
    # tensors name cuda:0, and the optimiser moves its moments to each parameter's device.
    try:
        return torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:
        if "numpy" not in str(err):
            raise ValueError(_unreadable(path, err)) from err
    # Written before the RNG state was stored as a tensor: allow numpy arrays, nothing else.
    with torch.serialization.safe_globals(_NUMPY_ARRAY_GLOBALS):
        try:
            return torch.load(path, weights_only=True, map_location="cpu")
        except Exception as err:
            raise ValueError(_unreadable(path, err)) from err


def _unreadable(path: Path, err: Exception) -> str:
    return (
        f"{path} cannot be read safely ({err}): it is damaged, or holds other objects than "
        "tensors and plain values; restore it from a copy, or train the run afresh"
    )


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
