"""`arfm train --policy.type lerobot:...`: LeRobot policies in arfm's own loop, on tiny offline models."""

from __future__ import annotations

import json

import pytest
import torch

from arfm.cli import main

pytestmark = pytest.mark.lerobot


def train(dataset, out, kind="pi0", steps=4, *extra, resume=False):
    args = [
        "train", "--preset", "tiny", "--policy.type", f"lerobot:{kind}", "--lerobot.tiny", "true",
        "--dataset", str(dataset), "--method", "arfm", "--steps", str(steps),
        "--batch_size", "4", "--out", str(out), "--progress", "false", "--run.save_every", "2", *extra,
    ]  # fmt: skip
    return main([*args, "--resume"] if resume else args)


def log_rows(out):
    return [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["pi0", "smolvla"])
def test_arfm_steps_on_a_lerobot_policy_and_lerobots_loaders_read_its_checkpoint(
    camera_dataset, tmp_path, kind
):
    """LeRobot's own loaders read OUT/checkpoints/last/pretrained_model: the policy class's
    from_pretrained, make_pre_post_processors, and the calls `lerobot-eval --policy.path=DIR`
    makes (PreTrainedConfig.from_pretrained, make_policy for an environment, the processors
    from the folder); all get the EMA weights that arfm evaluates with."""
    from contextlib import nullcontext

    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.envs.configs import MetaworldEnv
    from lerobot.policies.factory import get_policy_class, make_policy, make_pre_post_processors

    from arfm.policies.lerobot.pi0 import TinySizes, local_tokenizer, tiny_backbone
    from arfm.train.checkpoint import load_policy
    from tests.policies.lerobot.test_adapter import raw_batch

    out = tmp_path / "run"
    assert train(camera_dataset, out, kind, 4, "--optim.ema_decay", "0.9") == 0
    rows = log_rows(out)
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    assert all(0.01 - 1e-6 <= r["train/alpha"] <= 5.0 and r["train/ess_frac"] > 0 for r in rows)
    config = json.loads((out / "train_config.json").read_text())
    # LeRobot's optimiser preset for the policy, fitted to the 4-step run as lerobot-train does.
    expected = {"pi0": (0.01, 1.0, 2.5e-5), "smolvla": (1e-10, 10.0, 1e-4)}[kind]
    optim = config["optim"]
    assert (optim["weight_decay"], optim["grad_clip"], optim["lr"]) == expected
    assert optim["decay_steps"] == 4

    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    files = {p.name for p in ckpt.iterdir()}
    assert {"config.json", "model.safetensors", "policy_preprocessor.json"} <= files
    assert {"policy_postprocessor.json", "arfm_lerobot.json", "train_config.json"} <= files
    ours, _ = load_policy(out)  # what arfm eval runs
    raw, _ = load_policy(out, prefer_ema=False)
    mine, trained = ours.policy.state_dict(), raw.policy.state_dict()
    assert any(not torch.equal(mine[k], trained[k]) for k in mine)  # the EMA is not the raw
    record = json.loads((ckpt / "arfm_lerobot.json").read_text())
    # A tiny pi0 only: its backbone sizes (recorded beside) and its tokenizer, made in code.
    tiny = tiny_backbone(kind, TinySizes(**record["tiny"])) if kind == "pi0" else nullcontext()
    tokenizer = {"tokenizer_processor": {"tokenizer": local_tokenizer()}} if kind == "pi0" else {}
    # LeRobot's Meta-World environment as this dataset's: its two 32-px cameras and proprio.
    env = MetaworldEnv()
    cams = {cam.rsplit(".", 1)[-1]: cam for cam in ours.config.cameras}
    env.features = {
        "action": PolicyFeature(type=FeatureType.ACTION, shape=(4,)),
        "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(4,)),
        **{k: PolicyFeature(type=FeatureType.VISUAL, shape=(32, 32, 3)) for k in cams},
    }
    env.features_map = {"action": "action", "agent_pos": "observation.state", **cams}
    with tiny:
        theirs = get_policy_class(kind).from_pretrained(ckpt)
        cfg = PreTrainedConfig.from_pretrained(ckpt)
        cfg.pretrained_path = ckpt
        evaluated = make_policy(cfg=cfg, env_cfg=env, rename_map={})
    for policy in (theirs, evaluated):
        for key, value in policy.state_dict().items():
            torch.testing.assert_close(value, mine[key], rtol=0, atol=0)
    pre, post = make_pre_post_processors(
        policy_cfg=cfg,
        pretrained_path=cfg.pretrained_path,
        preprocessor_overrides={
            "device_processor": {"device": "cpu"},
            "rename_observations_processor": {"rename_map": {}},
            **tokenizer,
        },
    )
    batch = raw_batch(ours, camera_dataset)
    obs = {k: batch[k] for k in (*ours.config.cameras, "observation.state", "task")}
    action = post(evaluated.select_action(pre(obs)))
    assert action.shape == (4, 4) and torch.isfinite(action).all()


@pytest.mark.slow
@pytest.mark.parametrize("extra", [(), ("--lerobot.dtype", "bfloat16", "--optim.ema_decay", "0.9")])
def test_resume_is_exact(camera_dataset, tmp_path, extra):
    """2 steps, then resumed to 4, equal 4 straight steps: the weights evaluated with, the raw
    weights of a run with an EMA, and every logged loss. (LeRobot's preset fits the schedule
    to the run's first length, so a run lengthened on resume keeps its schedule: the schedule
    here is arfm's, the same whatever --steps.) In bfloat16 the EMA is kept in float32, which
    the checkpoint stores beside the rounded weights."""
    fixed = ("--lerobot.optimizer_preset", "false", *extra)
    assert train(camera_dataset, tmp_path / "straight", "pi0", 4, *fixed) == 0
    assert train(camera_dataset, tmp_path / "split", "pi0", 2, *fixed) == 0
    assert train(camera_dataset, tmp_path / "split", "pi0", 4, *fixed, resume=True) == 0
    from safetensors.torch import load_file

    from arfm.train.checkpoint import EMA_FLOAT32, TRAINING_WEIGHTS, checkpoint_at

    files = ["model.safetensors"]
    if extra:
        files += [f"../training_state/{TRAINING_WEIGHTS}", f"../training_state/{EMA_FLOAT32}"]
    for name in files:
        a = load_file(checkpoint_at(tmp_path / "straight", 4) / name)
        b = load_file(checkpoint_at(tmp_path / "split", 4) / name)
        assert a.keys() == b.keys()
        for key, value in a.items():
            torch.testing.assert_close(b[key], value, rtol=0, atol=0)
    rows = log_rows(tmp_path / "split")
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    assert [r["train/loss"] for r in rows] == [
        r["train/loss"] for r in log_rows(tmp_path / "straight")
    ]


def test_options_override_lerobots_preset_and_bad_combinations_fail(camera_dataset, tmp_path):
    import argparse

    from arfm.train.cli import add_arguments, build_config

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(
        ["--policy.type", "lerobot:pi05", "--policy.path", "", "--optim.weight_decay", "0.5"]
    )
    config = build_config(args)
    assert config.lerobot.kind == "pi05" and config.optim.weight_decay == 0.5
    assert config.optim.grad_clip == 1.0  # the rest from pi05's preset
    plain = build_config(parser.parse_args(["--policy.type", "pi0_mini"]))
    assert plain.lerobot.kind == "" and plain.optim.grad_clip == 10.0
    with pytest.raises(SystemExit):
        parser.parse_args(["--policy.type", "lerobot:act"])
    assert main(["train", "--policy.type", "lerobot:pi0", "--method", "reinbot",
                 "--dataset", str(camera_dataset)]) == 2  # fmt: skip
    missing = tmp_path / "no_ckpt"
    missing.mkdir()
    assert main(["train", "--policy.type", "lerobot:pi0", "--policy.path", str(missing),
                 "--dataset", str(camera_dataset), "--out", str(tmp_path / "o")]) == 2  # fmt: skip


@pytest.mark.slow
@pytest.mark.sim
def test_collect_label_train_evaluate_a_lerobot_policy_on_meta_world(tmp_path):
    """The whole path on real Meta-World data: scripted demonstrations with cameras, dense
    labels, ARFM steps on a tiny pi0, and the checkpoint in the seeded runner (whose suite and
    tasks default to the training data's)."""
    from arfm.envs.collect import CollectConfig, collect
    from arfm.rewards.labeller import label_dataset

    data = collect(
        CollectConfig(suite="tiny", out=str(tmp_path / "data"), episodes_per_task=2,
                      profiles=("clean", "noise_1.0"), image_size=32, workers=1, max_steps=40,
                      progress=False)
    )  # fmt: skip
    label_dataset(data)
    out = tmp_path / "run"
    assert train(data, out, "pi0", 2) == 0
    assert len(log_rows(out)) == 2
    result = tmp_path / "evaluated"
    args = ["eval", "--checkpoint", str(out), "--episodes_per_task", "2", "--max_steps", "10"]
    assert main([*args, "--n_envs", "4", "--noise", "0,0.2", "--out", str(result)]) == 0
    runs = json.loads((result / "eval.json").read_text())["runs"]
    assert [r["eval/noise_std"] for r in runs] == [0.0, 0.2]
    # The tiny pi0 executes its whole chunk of 8 before asking again: calls at steps 0 and 8.
    for run in runs:
        assert run["eval/n_episodes"] == 4 and run["eval/policy_calls"] == 2


@pytest.fixture
def fresh_accelerate_state():
    """accelerate keeps one mixed-precision setting per process; this test needs another."""
    from accelerate.state import AcceleratorState

    AcceleratorState._reset_state(reset_partial_state=True)
    yield
    AcceleratorState._reset_state(reset_partial_state=True)


@pytest.mark.slow
def test_bf16_parameters_and_autocast(camera_dataset, tmp_path, fresh_accelerate_state):
    """The GPU settings on the CPU: a pi0 built in bfloat16 under bf16 autocast trains."""
    out = tmp_path / "run"
    extra = ("--lerobot.dtype", "bfloat16", "--run.mixed_precision", "bf16")
    assert train(camera_dataset, out, "pi0", 2, *extra) == 0
    assert all(torch.isfinite(torch.tensor(r["train/loss"])) for r in log_rows(out))
    from safetensors.torch import load_file

    weights = load_file(out / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors")
    expert = [v for k, v in weights.items() if "gemma_expert" in k and "layers.0.mlp" in k]
    assert expert and all(v.dtype == torch.bfloat16 for v in expert)


def test_checkpoint_names_are_lerobots():
    """The folder and file names lerobot-train uses, and its step numbers: six digits, more past
    999999 (where LeRobot pads every name of a run to its total's width; arfm, whose --resume
    may lengthen a run, does not)."""
    from lerobot.common.train_utils import get_step_identifier
    from lerobot.utils import constants

    from arfm.train import checkpoint as ckpt_io

    assert ckpt_io.CHECKPOINTS == constants.CHECKPOINTS_DIR
    assert ckpt_io.LAST == constants.LAST_CHECKPOINT_LINK
    assert ckpt_io.PRETRAINED == constants.PRETRAINED_MODEL_DIR
    assert ckpt_io.STATE_DIR == constants.TRAINING_STATE_DIR
    assert ckpt_io.TRAINING_STEP == constants.TRAINING_STEP
    for step, total in ((0, 1), (500, 40_000), (999_999, 999_999), (1_000_000, 1_000_000)):
        assert ckpt_io.step_name(step) == get_step_identifier(step, total)
        assert ckpt_io.checkpoint_step(ckpt_io.step_name(step)) == step
    assert get_step_identifier(500, 2_000_000) == "0000500" != ckpt_io.step_name(500)
    assert ckpt_io.checkpoint_step("0000500") == 500  # such a name still reads
