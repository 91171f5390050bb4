"""Building a LeRobot policy for arfm (new, tiny, or from a pretrained folder) and loading one back.

Building goes through LeRobot's own factory (``make_policy``, ``make_pre_post_processors``) with
the overrides ``lerobot-train`` uses when fine-tuning a checkpoint on a new dataset (the new
dataset's normalisation statistics, the device, camera renames), so a policy trained here and one
trained by ``lerobot-train`` see the same inputs. A saved policy is a plain LeRobot pretrained
folder (``config.json``, ``model.safetensors``, ``policy_preprocessor*.json/.safetensors``,
``policy_postprocessor*``) that ``PI0Policy.from_pretrained`` and ``make_pre_post_processors``
load, plus ``arfm_lerobot.json`` (the kind, and the sizes of a tiny model).
"""

from __future__ import annotations

import contextlib
import json
from dataclasses import asdict
from pathlib import Path

import torch

from arfm.io import read_json_object
from arfm.policies.lerobot.adapter import ACTION, SIDE_FILE, STATE, TINY_VLM, LeRobotFlowPolicy
from arfm.policies.lerobot.config import KINDS, LeRobotConfig
from arfm.policies.lerobot.pi0 import TinySizes
from arfm.policies.lerobot.processor_check import check_processors
from arfm.policies.weights import check_loaded


@contextlib.contextmanager
def tokenizer_override(tokenizer):
    """While active, LeRobot's processors get ``tokenizer`` for any tokenizer name they load."""
    if tokenizer is None:
        yield
        return
    from lerobot.processor import tokenizer_processor

    class _Fixed:
        @staticmethod
        def from_pretrained(*args, **kwargs):
            return tokenizer

    saved = tokenizer_processor.AutoTokenizer
    tokenizer_processor.AutoTokenizer = _Fixed
    try:
        yield
    finally:
        tokenizer_processor.AutoTokenizer = saved


def _tokenizer(kind: str, record: dict):
    if record.get("tokenizer"):
        from transformers import AutoTokenizer

        return AutoTokenizer.from_pretrained(record["tokenizer"], local_files_only=True)
    if record.get("tiny") is not None and kind in ("pi0", "pi05"):
        from arfm.policies.lerobot.pi0 import local_tokenizer

        return local_tokenizer()
    return None


def _backbone(kind: str, record: dict):
    """The tiny-backbone context for a tiny pi0/pi05, else a no-op."""
    if record.get("tiny") is None or kind not in ("pi0", "pi05"):
        return contextlib.nullcontext()
    from arfm.policies.lerobot.pi0 import tiny_backbone

    return tiny_backbone(kind, TinySizes(**record["tiny"]))


def _own_vlm(policy_cfg, folder: Path) -> dict:
    """A tiny smolvla saved by arfm reads its VLM from the copy in its own folder (so a moved
    checkpoint still loads): repoints ``policy_cfg`` there; the preprocessor overrides to match."""
    if not (folder / TINY_VLM).is_dir():
        return {}
    policy_cfg.vlm_model_name = str((folder / TINY_VLM).resolve())
    return {"tokenizer_processor": {"tokenizer_name": policy_cfg.vlm_model_name}}


def dataset_metadata(root: str | Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    root = Path(root)
    info = read_json_object(root / "meta" / "info.json")
    return LeRobotDatasetMetadata(info.get("repo_id") or f"local/{root.name}", root=root)


def pretrained_folder(path: str | Path) -> Path:
    """The LeRobot pretrained folder that ``--policy.path`` names, absolute: a folder with
    ``config.json``, the newest ``pretrained_model`` of an arfm or lerobot-train run or checkpoint
    folder, or a hub id (``lerobot/smolvla_base``) found in the local hub cache (:mod:`arfm.hub`;
    nothing is downloaded). FileNotFoundError says what is missing and how to fetch it."""
    from arfm.hub import resolve_model

    folder = resolve_model(str(path))
    if (folder / "config.json").is_file():
        return folder
    from arfm.train.checkpoint import resolve_checkpoint

    try:
        newest = resolve_checkpoint(folder)
    except (FileNotFoundError, ValueError):
        newest = None
    if newest is not None and (newest / "config.json").is_file():
        return newest
    raise FileNotFoundError(
        f"{path} is not a LeRobot pretrained folder (no config.json); download one first, e.g. "
        f"`hf download lerobot/pi0_base --local-dir {path}`, or name a model in the local hub "
        "cache by its id (lerobot/pi0_base after `hf download lerobot/pi0_base`)"
    )


def config_class(kind: str):
    """LeRobot's config class of ``kind`` (importing lerobot.policies registers them)."""
    import lerobot.policies  # noqa: F401
    from lerobot.configs.policies import PreTrainedConfig

    return PreTrainedConfig.get_choice_class(kind)


def _new_config(cfg: LeRobotConfig, meta, work_dir: Path | None):
    """A new (random-weight) policy config of ``cfg.kind``, tiny when ``cfg.tiny``."""

    overrides: dict = {}
    if cfg.chunk_size is not None:
        overrides["chunk_size"] = cfg.chunk_size
        overrides["n_action_steps"] = cfg.n_action_steps or cfg.chunk_size
    elif cfg.n_action_steps is not None:
        overrides["n_action_steps"] = cfg.n_action_steps
    if cfg.tiny:
        from lerobot.utils.feature_utils import dataset_to_policy_features

        features = dataset_to_policy_features(meta.features)
        sizes = [f.shape[-1] for f in features.values() if len(f.shape) == 3]
        if not sizes:
            raise ValueError(
                f"{meta.root} has no camera: LeRobot's {cfg.kind} needs images (collect with "
                "cameras, e.g. `arfm collect --image_size 32`)"
            )
        if cfg.kind == "smolvla":
            from arfm.policies.lerobot import smolvla

            if work_dir is None:
                raise ValueError("a tiny smolvla needs a folder for its tiny VLM")
            vlm = smolvla.write_tiny_vlm(Path(work_dir) / TINY_VLM, instructions=meta.tasks.index)
            inputs = {k: f for k, f in features.items() if k != ACTION}
            return smolvla.tiny_config(inputs, {ACTION: features[ACTION]}, vlm, **overrides)
        overrides.setdefault("chunk_size", 8)
        overrides.setdefault("n_action_steps", overrides["chunk_size"])
        # Padded widths of 8, or the dataset's own when wider (a bimanual arm's 14 dims).
        width = {k: f.shape[0] for k, f in features.items() if len(f.shape) == 1}
        overrides |= {
            "max_state_dim": max(8, width.get(STATE, 0)),
            "max_action_dim": max(8, width.get(ACTION, 0)),
            "image_resolution": (sizes[0], sizes[0]),
        }
    return config_class(cfg.kind)(**overrides)


def build(
    cfg: LeRobotConfig,
    dataset: str | Path,
    device: str | torch.device = "cpu",
    work_dir: str | Path | None = None,
) -> LeRobotFlowPolicy:
    """The policy ``cfg`` names, fitted to the dataset at ``dataset``: a pretrained folder
    (``cfg.path``) with the dataset's normalisation statistics, or new random weights."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    meta = dataset_metadata(dataset)
    renames = cfg.renames()
    tiny = None
    if cfg.tiny:  # a tiny smolvla's sizes are in its VLM folder's config, not here
        tiny = asdict(TinySizes()) if cfg.kind != "smolvla" else {}
    record = {"kind": cfg.kind, "tiny": tiny, "tokenizer": cfg.tokenizer, "renames": renames}
    pre_over: dict = {}
    if cfg.path:
        path = pretrained_folder(cfg.path)
        check_processors(path)  # before LeRobot builds any step from the folder
        side = path / SIDE_FILE
        if side.is_file():  # an arfm-saved (maybe tiny) policy being fine-tuned again
            saved = json.loads(side.read_text())
            record["tiny"] = saved.get("tiny")
            record["tokenizer"] = record["tokenizer"] or saved.get("tokenizer", "")
        policy_cfg = PreTrainedConfig.from_pretrained(path)
        policy_cfg.pretrained_path = path
        pre_over |= _own_vlm(policy_cfg, path)
        if cfg.n_action_steps is not None:
            policy_cfg.n_action_steps = cfg.n_action_steps
    else:
        policy_cfg = _new_config(cfg, meta, Path(work_dir) if work_dir else None)
    if policy_cfg.type != cfg.kind:
        raise ValueError(f"{cfg.path} holds a {policy_cfg.type!r} policy, not {cfg.kind!r}")
    policy_cfg.device = str(device)
    if hasattr(policy_cfg, "dtype"):
        policy_cfg.dtype = cfg.dtype
    if cfg.gradient_checkpointing and hasattr(policy_cfg, "gradient_checkpointing"):
        policy_cfg.gradient_checkpointing = True
    with _backbone(cfg.kind, record):
        policy = make_policy(policy_cfg, ds_meta=meta, rename_map=renames or None)
    if cfg.path:
        check_loaded(policy, path)  # LeRobot's loader leaves what it cannot read random
    stats = meta.stats
    pre_over |= {
        "device_processor": {"device": str(device)},
        "normalizer_processor": {
            "features": {**policy.config.input_features, **policy.config.output_features},
            "norm_map": policy.config.normalization_mapping,
            "stats": stats,
        },
        "rename_observations_processor": {"rename_map": renames},
    }
    post_over = {
        "unnormalizer_processor": {
            "features": policy.config.output_features,
            "norm_map": policy.config.normalization_mapping,
            "stats": stats,
        }
    }
    with tokenizer_override(_tokenizer(cfg.kind, record)):
        if cfg.path:
            pre, post = make_pre_post_processors(
                policy_cfg,
                pretrained_path=str(path),
                preprocessor_overrides=pre_over,
                postprocessor_overrides=post_over,
            )
        else:
            pre, post = make_pre_post_processors(policy_cfg, dataset_stats=stats)
    return LeRobotFlowPolicy(cfg.kind, policy, pre, post, record)


def optimizer_preset(cfg: LeRobotConfig, steps: int) -> dict:
    """LeRobot's AdamW + cosine preset for ``cfg``'s policy (the pretrained folder's config, or
    the kind's defaults) as :class:`arfm.train.config.OptimConfig` fields. As in lerobot-train,
    a run shorter than the decay is fitted to it: warm-up and decay scaled by steps / decay."""
    if cfg.path:
        values = read_json_object(pretrained_folder(cfg.path) / "config.json")
    else:
        values = vars(config_class(cfg.kind)())
    warmup, decay = values["scheduler_warmup_steps"], values["scheduler_decay_steps"]
    if steps < decay:
        warmup, decay = int(warmup * steps / decay), steps
    beta1, beta2 = values["optimizer_betas"]
    return {
        "lr": values["optimizer_lr"],
        "final_lr": values["scheduler_decay_lr"],
        "warmup_steps": warmup,
        "decay_steps": decay,
        "beta1": beta1,
        "beta2": beta2,
        "eps": values["optimizer_eps"],
        "weight_decay": values["optimizer_weight_decay"],
        "grad_clip": values["optimizer_grad_clip_norm"],
    }


def is_lerobot_folder(directory: str | Path) -> bool:
    """A pretrained folder of a LeRobot pi0 / pi05 / smolvla (arfm's, the plugin's, or LeRobot's)."""
    directory = Path(directory)
    if (directory / SIDE_FILE).is_file():
        return True
    try:
        policy_type = read_json_object(directory / "config.json").get("type", "")
    except (OSError, ValueError, AttributeError):
        return False
    return policy_type.removeprefix("arfm_") in KINDS


def load(directory: str | Path, device: str | torch.device = "cpu") -> LeRobotFlowPolicy:
    """A saved policy (weights, processors and their statistics as saved): one that
    :meth:`LeRobotFlowPolicy.save_pretrained` wrote, or any LeRobot pi0 / pi05 / smolvla
    pretrained folder, including the plugin's (``arfm_pi0``, ...) from ``lerobot-train``."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    directory = Path(directory)
    if not (directory / "config.json").is_file():
        raise FileNotFoundError(f"{directory} is not a LeRobot pretrained folder (no config.json)")
    policy_type = read_json_object(directory / "config.json").get("type", "")
    kind = policy_type.removeprefix("arfm_")
    if kind not in KINDS:
        raise ValueError(f"{directory} holds a {policy_type!r} policy, not pi0, pi05 or smolvla")
    check_processors(directory)  # before LeRobot builds any step from the folder
    side = directory / SIDE_FILE
    record = {"kind": kind, "tiny": None, "tokenizer": "", "renames": {}}
    if side.is_file():
        record = json.loads(side.read_text())
    policy_cfg = PreTrainedConfig.from_pretrained(directory)
    policy_cfg.device = str(device)
    if getattr(
        getattr(policy_cfg, "arfm", None), "tiny", False
    ):  # the plugin's tiny builds its own backbone
        from arfm.policies.lerobot.pi0 import local_tokenizer

        tokenizer = local_tokenizer()
    else:
        tokenizer = _tokenizer(kind, record)
    overrides = {"device_processor": {"device": str(device)}} | _own_vlm(policy_cfg, directory)
    with _backbone(kind, record):
        policy = get_policy_class(policy_type).from_pretrained(directory, config=policy_cfg)
    check_loaded(policy, directory)  # LeRobot's loader leaves what it cannot read random
    with tokenizer_override(tokenizer):
        pre, post = make_pre_post_processors(
            policy_cfg, pretrained_path=str(directory), preprocessor_overrides=overrides
        )
    return LeRobotFlowPolicy(kind, policy.to(device), pre, post, record)
