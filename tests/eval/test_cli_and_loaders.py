"""``arfm eval`` end to end, and learned policies through the checkpoint loaders."""

import json

import pytest

from arfm.cli import main
from arfm.eval.loaders import load_checkpoint

pytestmark = pytest.mark.sim


def test_eval_writes_one_run_per_noise_level(tmp_path, capsys):
    folder = tmp_path / "results" / "expert"
    args = ["eval", "--suite", "tiny", "--reference", "expert", "--noise", "0,0.2"]
    assert main([*args, "--episodes_per_task", "3", "--n_envs", "3", "--out", str(folder)]) == 0
    out = folder / "eval.json"
    results = json.loads(out.read_text())
    assert results["suite"] == "tiny" and results["policy"] == "expert"
    assert [r["eval/noise_std"] for r in results["runs"]] == [0.0, 0.2]
    for run in results["runs"]:
        assert run["eval/n_episodes"] == 6 and run["eval/sr"] >= 0.8
        assert set(run["eval/tasks"]) == {"reach-v3", "coffee-button-v3"}
    assert [p.name for p in folder.iterdir()] == ["eval.json"]  # no temporary, no videos folder
    assert "noise 0.2: SR" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--suite", "nope", "--reference", "expert"], "unknown suite 'nope'"),
        (["--suite", "tiny", "--reference", "expert", "--tasks", "push-v3"], "not in suite"),
        (["--suite", "tiny", "--reference", "expert", "--episodes_per_task", "0"], "must be"),
        (["--suite", "tiny", "--reference", "expert", "--noise", "0,-1"], "sigma must be"),
        (["--suite", "tiny", "--reference", "expert", "--image_size", "3"], "image_size must be"),
        (["--suite", "tiny", "--checkpoint", "/nonexistent/run"], "no checkpoint at"),
        (["--suite", "tiny"], "give either --reference expert|random or --checkpoint CKPT"),
        (["--suite", "tiny", "--reference", "expert", "--checkpoint", "x"], "CKPT (not both)"),
        (["--reference", "expert"], "--suite is needed with --reference"),
    ],
)
def test_eval_bad_arguments_name_the_problem(tmp_path, capsys, args, message):
    out = tmp_path / "r"
    assert main(["eval", *args, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err and not out.exists()


def test_eval_videos_go_into_the_out_folder_by_default(tmp_path):
    args = ["eval", "--suite", "tiny", "--reference", "expert", "--episodes_per_task", "1"]
    args += ["--max_steps", "5", "--video_episodes", "1", "--video_size", "32"]
    assert main([*args, "--out", str(tmp_path / "r")]) == 0
    assert len(list((tmp_path / "r" / "videos").glob("*.mp4"))) == 2  # one per task


def test_eval_out_is_a_folder_and_a_json_path_is_refused_with_the_fix(tmp_path, capsys):
    args = ["eval", "--suite", "tiny", "--reference", "expert", "--out", str(tmp_path / "r.json")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "--out is the output folder; the results are written to OUT/eval.json" in err
    assert f"--out {tmp_path / 'r'}" in err and not (tmp_path / "r.json").exists()


def test_eval_refuses_an_unwritable_output_before_evaluating(tmp_path, capsys, monkeypatch):
    from arfm.eval import runner

    def never(*args, **kwargs):
        raise AssertionError("evaluated although the output cannot be written")

    monkeypatch.setattr(runner.Runner, "run", never)
    blocker = tmp_path / "file"
    blocker.write_text("")
    args = ["eval", "--suite", "tiny", "--reference", "expert", "--out", str(blocker / "r")]
    assert main(args) == 2
    assert "cannot write eval.json into" in capsys.readouterr().err


def test_eval_options_are_the_runner_config_fields(tmp_path):
    import argparse

    from arfm import config as cfg_io
    from arfm.eval.cli import EvalOptions, add_arguments
    from arfm.eval.config import RunnerConfig

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(
        ["--out", "r", "--suite", "tiny", "--reference", "expert", "--video_episodes", "2",
         "--video_dir", "v", "--video_size", "128", "--noise", "0,0.1"]
    )  # fmt: skip
    assert cfg_io.build(EvalOptions, args) == EvalOptions("r", "expert", noise=(0.0, 0.1))
    runner = cfg_io.build(RunnerConfig, args, {"noise_std": 0.0})
    assert (runner.video_episodes, runner.video_dir, runner.video_size) == (2, "v", 128)
    with pytest.raises(SystemExit):  # --out is required
        parser.parse_args(["--reference", "expert"])


@pytest.mark.slow
@pytest.mark.parametrize("method", ["fm", "reinbot"])
def test_a_trained_policy_checkpoint_runs_in_the_runner(tmp_path, method):
    import torch

    from arfm.policies import Pi0MiniConfig
    from arfm.train.checkpoint import save_config
    from arfm.train.config import ObjectiveConfig, TrainConfig
    from arfm.train.policy import build_policy

    torch.manual_seed(0)
    config = Pi0MiniConfig(
        obs_mode="state", horizon=6, n_action_steps=3, max_text_tokens=12,
        width=32, expert_width=24, depth=2, heads=2, head_dim=8, mlp_ratio=2.0,
    )  # fmt: skip
    train_config = TrainConfig(policy=config, objective=ObjectiveConfig(method=method))
    policy = build_policy(train_config)
    if method == "reinbot":
        with torch.no_grad():
            # the predicted return reaches the actions (the encoder's output starts at zero)
            policy.rtg_encoder[2].weight.normal_(std=0.3)
    ckpt = tmp_path / "ckpt"
    policy.save_pretrained(ckpt)
    save_config(ckpt / "train_config.json", train_config)
    assert type(load_checkpoint(ckpt).policy.policy) is type(policy)  # pi0_mini or reinbot
    out = tmp_path / "r"
    args = ["eval", "--suite", "tiny", "--checkpoint", str(ckpt), "--episodes_per_task", "2"]
    assert main([*args, "--max_steps", "7", "--n_envs", "4", "--out", str(out)]) == 0
    (run,) = json.loads((out / "eval.json").read_text())["runs"]
    # 7 steps in chunks of n_action_steps = 3 (the policy's own setting): calls at 0, 3, 6.
    assert run["eval/n_episodes"] == 4 and run["eval/policy_calls"] == 3
    assert run["eval/env_steps"] == 4 * 7
    if method == "fm":
        # more actions per chunk than the policy's own 3, up to its horizon 6: calls at 0 and 5
        argv = [*args, "--max_steps", "7", "--n_action_steps", "5", "--out", str(tmp_path / "5")]
        assert main(argv) == 0
        (run,) = json.loads((tmp_path / "5" / "eval.json").read_text())["runs"]
        assert run["eval/policy_calls"] == 2
        argv = [*args, "--n_action_steps", "7", "--out", str(tmp_path / "7")]
        assert main(argv) == 2
        assert not (tmp_path / "7" / "eval.json").exists()


def test_a_device_torch_cannot_use_here_is_refused_by_name(monkeypatch):
    import torch

    from arfm.eval.loaders import torch_device

    assert torch_device("cpu") == "cpu"
    with pytest.raises(ValueError, match="--device bogus: not a torch device"):
        torch_device("bogus")
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert torch_device("auto") == "cpu"
    with pytest.raises(ValueError, match="--device cuda: this machine has no CUDA GPU"):
        torch_device("cuda")
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert torch_device("cuda:0") == "cuda:0"
    with pytest.raises(ValueError, match="has 1 CUDA GPU"):
        torch_device("cuda:1")
