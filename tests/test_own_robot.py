"""The README's "Your own robot" path, end to end, on two robots that are not Meta-World.

For an SO-100-style single arm (no success column, failed episodes listed in a file) and an
ALOHA-style bimanual pair (three cameras, a success column), each written with LeRobot's own
dataset writer (tests/foreign_robots.py): ``arfm label`` with no key flags, ``arfm train`` of a
tiny LeRobot pi0 and smolvla with the defaults a LeRobot policy gets, and the checkpoint loaded
by LeRobot itself, as ``lerobot-record --policy.path`` / ``lerobot-eval --policy.path`` load one
(``PreTrainedConfig.from_pretrained`` + ``make_policy`` + the processors from the folder), and
asked for an action.
"""

from __future__ import annotations

import json
import shutil
from contextlib import nullcontext

import pytest
import torch

from arfm.cli import main
from arfm.data.labels import SUMMARY_FILE
from arfm.rewards.components import COMPONENTS

pytestmark = [pytest.mark.lerobot, pytest.mark.slow]


@pytest.fixture(scope="module", params=["so100", "aloha"])
def labelled(request, tmp_path_factory):
    """(layout, dataset root labelled by `arfm label` with no key flags)."""
    source = request.getfixturevalue(f"{request.param}_dataset")
    root = tmp_path_factory.mktemp(request.param) / "data"
    shutil.copytree(source, root)
    argv = ["label", "--dataset.root", str(root), "--workers", "1", "--progress", "false"]
    if request.param == "so100":  # no success column: the operator's list of failed episodes
        (root.parent / "outcomes.json").write_text(json.dumps({"failed": [1]}))
        argv += ["--success_file", str(root.parent / "outcomes.json")]
    assert main([*argv, "--plots", "false"]) == 0
    return request.param, root


def test_label_uses_every_component_and_finds_gripper_subgoals(labelled):
    layout, root = labelled
    summary = json.loads((root / SUMMARY_FILE).read_text())
    assert summary["components"]["used"] == [c.name for c in COMPONENTS]
    assert summary["segments_per_episode"]["max"] > 1  # the gripper's changes cut episodes
    dims = summary["inputs"]["gripper_dims"]
    assert dims == ([5] if layout == "so100" else [6, 13])


@pytest.mark.parametrize("kind", ["pi0", "smolvla"])
def test_train_with_defaults_and_lerobot_loads_the_checkpoint(labelled, kind, tmp_path):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from arfm.policies.lerobot.factory import dataset_metadata
    from arfm.policies.lerobot.pi0 import TinySizes, local_tokenizer, tiny_backbone
    from arfm.train.checkpoint import load_policy
    from tests.policies.lerobot.test_adapter import raw_batch

    layout, root = labelled
    out = tmp_path / "run"
    argv = [
        "train", "--policy.type", f"lerobot:{kind}", "--lerobot.tiny", "true",
        "--dataset.root", str(root), "--method", "arfm", "--steps", "2", "--batch_size", "4",
        "--out", str(out), "--progress", "false",
    ]  # fmt: skip
    assert main(argv) == 0
    config = json.loads((out / "train_config.json").read_text())
    assert config["preset"] == "finetune"  # a LeRobot policy's default, not the demo's
    assert config["objective"]["solver"]["lam"] == "auto"  # not the paper's pinned 5e-4
    rows = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2]
    assert all(torch.isfinite(torch.tensor(r["train/loss"])) for r in rows)

    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    ours, _ = load_policy(out)
    record = json.loads((ckpt / "arfm_lerobot.json").read_text())
    tiny = tiny_backbone(kind, TinySizes(**record["tiny"])) if kind == "pi0" else nullcontext()
    tokenizer = {"tokenizer_processor": {"tokenizer": local_tokenizer()}} if kind == "pi0" else {}
    with tiny:
        cfg = PreTrainedConfig.from_pretrained(ckpt)
        cfg.pretrained_path = ckpt
        policy = make_policy(cfg=cfg, ds_meta=dataset_metadata(root))
    mine = ours.policy.state_dict()
    for key, value in policy.state_dict().items():
        torch.testing.assert_close(value, mine[key], rtol=0, atol=0)
    pre, post = make_pre_post_processors(
        policy_cfg=cfg,
        pretrained_path=ckpt,
        preprocessor_overrides={"device_processor": {"device": "cpu"}, **tokenizer},
    )
    batch = raw_batch(ours, root)
    obs = {k: batch[k] for k in (*ours.config.cameras, "observation.state", "task")}
    action = post(policy.select_action(pre(obs)))
    action_dim = 6 if layout == "so100" else 14
    assert action.shape == (4, action_dim) and torch.isfinite(action).all()
