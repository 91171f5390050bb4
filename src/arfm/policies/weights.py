"""Checkpoint weights read strictly: every tensor of the model comes from the file, the file holds
nothing the model lacks, shapes agree, and every value is finite; otherwise a
:class:`WeightsError` that names the file and the keys.

LeRobot's loaders are lenient: pi0's and pi05's ``from_pretrained`` print a warning and return the
model with its random initialisation after any error while reading the file (a truncated file, a
``config.json`` whose ``type`` was changed, missing tensors), and smolvla's logs the missing keys
and goes on. Evaluated, such a policy reports random weights as a result. So arfm reads its own
checkpoints through :func:`load_into`, and checks what a LeRobot loader built with
:func:`check_loaded`.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

WEIGHTS_FILE = "model.safetensors"


class WeightsError(ValueError):
    """A checkpoint's weights do not fit the policy its configuration describes, or cannot be read."""


def _unreadable(path: Path, err: Exception) -> WeightsError:
    return WeightsError(
        f"{path} cannot be read ({type(err).__name__}: {err}): the file is cut short or corrupt; "
        "use another checkpoint (each step's folder under checkpoints/ holds one)"
    )


def _require(path: Path) -> None:
    if not path.is_file():
        raise WeightsError(f"{path} is missing: the checkpoint has no weights")


def read(path: str | Path, device: str | torch.device = "cpu") -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file, or a :class:`WeightsError` naming it."""
    from safetensors.torch import load_file

    path = Path(path)
    _require(path)
    try:
        return load_file(str(path), device=str(device))
    except Exception as err:  # safetensors raises its own error type, or OSError, or ValueError
        raise _unreadable(path, err) from None


def shapes(path: str | Path) -> dict[str, tuple[int, ...]]:
    """Each tensor's shape in a safetensors file, from its header (no tensor is read)."""
    from safetensors import safe_open

    path = Path(path)
    _require(path)
    try:
        with safe_open(str(path), framework="pt") as f:
            names = f.keys()  # safe_open is not iterable
            return {key: tuple(f.get_slice(key).get_shape()) for key in names}
    except Exception as err:
        raise _unreadable(path, err) from None


def _listing(keys: list[str], limit: int = 4) -> str:
    shown = ", ".join(keys[:limit])
    return shown + (f" and {len(keys) - limit} more" if len(keys) > limit else "")


def mismatch(module: nn.Module, found: dict[str, tuple[int, ...]]) -> str | None:
    """What keeps tensors of these shapes from being ``module``'s weights, in words; None if they
    are. A tensor the file lacks is no problem when it shares storage with one it holds (tied
    embeddings are stored once)."""
    own = module.state_dict()
    covered: set[int] = set()
    for key, tensor in own.items():
        if key in found:
            covered.add(tensor.untyped_storage().data_ptr())
    missing = sorted(
        key
        for key, tensor in own.items()
        if key not in found and tensor.untyped_storage().data_ptr() not in covered
    )
    unexpected = sorted(key for key in found if key not in own)
    reshaped = sorted(
        f"{key} {list(found[key])} (model {list(own[key].shape)})"
        for key in found
        if key in own and tuple(own[key].shape) != found[key]
    )
    parts = []
    if missing:
        parts.append(f"{len(missing)} of the model's tensors are missing ({_listing(missing)})")
    if unexpected:
        parts.append(f"{len(unexpected)} are not the model's ({_listing(unexpected)})")
    if reshaped:
        parts.append(f"{len(reshaped)} have another shape ({_listing(reshaped)})")
    return "; ".join(parts) or None


def _refuse(path: Path, problem: str) -> WeightsError:
    return WeightsError(
        f"{path} does not hold the weights of the policy its config.json describes: {problem}. "
        "A config.json edited to another type or size, or weights of another run, would leave "
        "these tensors random; give the checkpoint its own config.json and weights"
    )


def check_finite(module: nn.Module, path: str | Path) -> None:
    """Refuse weights with a NaN or an infinity, naming the tensors."""
    bad = [
        key
        for key, tensor in module.state_dict().items()
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all())
    ]
    if bad:
        raise WeightsError(
            f"{path}: {len(bad)} weight tensors are not finite ({_listing(bad)}); "
            "the run diverged before this checkpoint: use an earlier one"
        )


def load_into(module: nn.Module, path: str | Path) -> None:
    """Load the safetensors file at ``path`` into ``module`` (in place), strictly and checked."""
    path = Path(path)
    device = next(module.parameters()).device
    state = read(path, device=device)
    problem = mismatch(module, {key: tuple(t.shape) for key, t in state.items()})
    if problem:
        raise _refuse(path, problem)
    module.load_state_dict(state, strict=False)  # strict in effect: only tied copies are absent
    check_finite(module, path)


def check_loaded(module: nn.Module, directory: str | Path, probes: int = 3) -> None:
    """Check that a LeRobot ``from_pretrained`` filled ``module`` from ``directory``: the file's
    keys (renamed as pi0's and pi05's loaders rename them) and shapes are the model's, a few of its
    tensors hold the file's values (a loader that gave up leaves the initial ones), and every
    weight is finite."""
    path = Path(directory) / WEIGHTS_FILE
    found = shapes(path)
    renamed = found
    fix = getattr(module, "_fix_pytorch_state_dict_keys", None)
    if fix is not None:  # pi0, pi05: LeRobot renames a checkpoint's keys, then prefixes "model."
        meta = {key: torch.empty(shape, device="meta") for key, shape in found.items()}
        renamed = {
            (key if key.startswith("model.") else f"model.{key}"): tuple(t.shape)
            for key, t in fix(meta, module.config).items()
        }
    problem = mismatch(module, renamed)
    if problem:
        raise _refuse(path, problem)
    _probe_values(module, path, sorted(found), probes)
    check_finite(module, path)


def _probe_values(module: nn.Module, path: Path, keys: list[str], probes: int) -> None:
    """Compare the first ``probes`` non-constant tensors of the file with the model's."""
    from safetensors import safe_open

    own = module.state_dict()
    checked = 0
    with safe_open(str(path), framework="pt") as f:
        for key in keys:
            if checked == probes:
                return
            name = key if key in own else f"model.{key}"
            if name not in own:
                continue
            stored = f.get_tensor(key)
            if (
                not stored.is_floating_point()
                or stored.numel() < 2
                or bool((stored == stored.flatten()[0]).all())
            ):
                continue  # a constant tensor (a fresh norm's ones) tells loaded from initial apart
            if not torch.equal(stored.to(own[name].dtype), own[name].detach().cpu()):
                raise WeightsError(
                    f"{path}: the policy's {name} does not hold the file's values: LeRobot's loader "
                    "did not load this checkpoint (its messages above say why); arfm refuses to "
                    "go on with initial weights"
                )
            checked += 1
