"""A LeRobot folder whose processor file names a step that runs code is refused before LeRobot
builds anything from it: arfm eval, arfm train --policy.path and --resume, arfm lerobot-plugin."""

from __future__ import annotations

import json
import shutil

import pytest

from arfm.cli import main
from arfm.policies.lerobot.processor_check import UntrustedProcessor, check_processors

pytestmark = pytest.mark.lerobot


@pytest.fixture(scope="module")
def trained(camera_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run"
    argv = [
        "train", "--preset", "tiny", "--policy.type", "lerobot:pi0", "--lerobot.tiny", "true",
        "--dataset", str(camera_dataset), "--method", "fm", "--steps", "2", "--batch_size", "2",
        "--out", str(out), "--progress", "false",
    ]  # fmt: skip
    assert main(argv) == 0
    return out


def _plant(run, tmp_path):
    """A copy of the run whose preprocessor has a step that would create ``marker``."""
    copy = tmp_path / "crafted"
    shutil.copytree(run, copy, symlinks=True)
    marker = tmp_path / "marker"
    path = copy / "checkpoints" / "last" / "pretrained_model" / "policy_preprocessor.json"
    pipeline = json.loads(path.read_text())
    step = {"class": "subprocess.Popen", "config": {"args": f"touch {marker}", "shell": True}}
    pipeline["steps"].insert(0, step)
    path.write_text(json.dumps(pipeline))
    return copy, marker


def test_lerobots_own_folders_pass(trained):
    check_processors(trained / "checkpoints" / "last" / "pretrained_model")


@pytest.mark.parametrize("route", ["eval", "policy.path", "resume", "lerobot-plugin"])
def test_a_crafted_step_runs_nothing_on_any_route(trained, camera_dataset, tmp_path, capsys, route):
    copy, marker = _plant(trained, tmp_path)
    ckpt = copy / "checkpoints" / "last" / "pretrained_model"
    train = ["train", "--preset", "tiny", "--policy.type", "lerobot:pi0", "--method", "fm"]
    train += ["--dataset", str(camera_dataset), "--batch_size", "2", "--progress", "false"]
    argv = {
        "eval": [
            "eval",
            "--checkpoint",
            str(copy),
            "--suite",
            "goal",
            "--out",
            str(tmp_path / "e"),
        ],
        "policy.path": [*train, "--policy.path", str(ckpt), "--out", str(tmp_path / "ft")],
        "resume": [*train, "--lerobot.tiny", "true", "--steps", "3", "--out", str(copy)],
        "lerobot-plugin": ["lerobot-plugin", str(ckpt), str(tmp_path / "plugin"), "--method", "fm"],
    }[route]
    if route == "resume":
        argv.append("--resume")
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert "policy_preprocessor.json: step 0" in err and "subprocess.Popen" in err
    assert not marker.exists()
    assert not (tmp_path / "plugin").exists()


def test_unknown_registry_names_and_outside_classes_are_refused(tmp_path):
    (tmp_path / "policy_preprocessor.json").write_text(
        json.dumps({"name": "p", "steps": [{"registry_name": "not_a_step"}]})
    )
    with pytest.raises(UntrustedProcessor, match="not_a_step"):
        check_processors(tmp_path)
    step = {"class": "lerobot.utils.constants.ACTION"}  # inside lerobot, but no step class
    (tmp_path / "policy_preprocessor.json").write_text(json.dumps({"steps": [step]}))
    with pytest.raises(UntrustedProcessor, match=r"constants\.ACTION"):
        check_processors(tmp_path)
    step = {"class": "lerobot.processor.normalize_processor.NormalizerProcessorStep"}
    (tmp_path / "policy_preprocessor.json").write_text(json.dumps({"steps": [step]}))
    check_processors(tmp_path)  # LeRobot's own step by its class path


def test_a_training_length_named_steps_is_not_a_pipeline(tmp_path):
    """lerobot-train's train_config.json (copied into pretrained_model) holds "steps": N, the
    training length; a processor file whose steps are not a list is still refused."""
    (tmp_path / "train_config.json").write_text(json.dumps({"steps": 3, "batch_size": 2}))
    check_processors(tmp_path)
    (tmp_path / "policy_postprocessor.json").write_text(json.dumps({"steps": 3}))
    with pytest.raises(UntrustedProcessor, match="'steps' is not a list"):
        check_processors(tmp_path)
