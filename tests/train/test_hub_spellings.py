"""lerobot-train's spellings in arfm train: --dataset.root / --dataset.repo_id and --policy.path
with a hub id, found offline in local caches laid out by hand here (nothing is downloaded)."""

import json
import shutil

import pytest

from arfm.cli import main
from arfm.hub import resolve_dataset


@pytest.fixture
def hf_home(tmp_path, monkeypatch):
    """An empty Hugging Face home: HF_HOME set, every other location left to its default."""
    home = tmp_path / "hf"
    monkeypatch.setenv("HF_HOME", str(home))
    for name in ("HF_HUB_CACHE", "HUGGINGFACE_HUB_CACHE", "HF_LEROBOT_HOME", "XDG_CACHE_HOME"):
        monkeypatch.delenv(name, raising=False)
    return home


def snapshot(cache, repo_type, repo_id, ref="main", commit="0123456789abcdef"):
    """The folder of a cached snapshot, as huggingface_hub lays it out (refs/REF names it)."""
    repo = cache / f"{repo_type}s--{repo_id.replace('/', '--')}"
    (repo / "refs").mkdir(parents=True, exist_ok=True)
    (repo / "refs" / ref).write_text(commit)
    folder = repo / "snapshots" / commit
    folder.mkdir(parents=True)
    return folder


def _dataset_stub(folder):
    (folder / "meta").mkdir(parents=True)
    (folder / "meta" / "info.json").write_text("{}")
    return folder


def test_a_dataset_id_resolves_in_lerobots_order_and_a_missing_one_says_how_to_fetch(
    hf_home, capsys
):
    with pytest.raises(FileNotFoundError) as missing:
        resolve_dataset("org/ds")
    text = str(missing.value)
    for looked in ("lerobot/org/ds", "lerobot/hub/datasets--org--ds", "hf/hub/datasets--org--ds"):
        assert looked in text
    assert (
        f"hf download org/ds --repo-type dataset --local-dir {hf_home / 'lerobot/org/ds'}" in text
    )
    assert main(["train", "--dataset.repo_id", "org/ds"]) == 2
    err = capsys.readouterr().err
    assert "hf download org/ds" in err and "Errno" not in err

    # `hf download org/ds --repo-type dataset` (the hub cache), then LeRobot's own download cache
    # (revision v3.0), then $HF_LEROBOT_HOME/org/ds: each found before the one above it.
    hub = _dataset_stub(snapshot(hf_home / "hub", "dataset", "org/ds"))
    assert resolve_dataset("org/ds") == hub
    lerobots = _dataset_stub(snapshot(hf_home / "lerobot/hub", "dataset", "org/ds", ref="v3.0"))
    assert resolve_dataset("org/ds") == lerobots
    local = _dataset_stub(hf_home / "lerobot" / "org" / "ds")
    assert resolve_dataset("org/ds") == local


def test_train_takes_lerobots_dataset_spellings_and_records_absolute_paths(
    labelled_dataset, hf_home, tmp_path, monkeypatch
):
    shutil.copytree(labelled_dataset, hf_home / "lerobot" / "org" / "ds")
    shutil.copytree(labelled_dataset, tmp_path / "data")
    monkeypatch.chdir(tmp_path)
    base = ["train", "--preset", "tiny", "--method", "fm", "--steps", "1", "--progress", "false"]
    for spelling, out, expected in (
        (["--dataset.repo_id", "org/ds"], "a", hf_home / "lerobot" / "org" / "ds"),
        (["--dataset.root", "data"], "b", tmp_path / "data"),
        (["--dataset.repo_id", "org/elsewhere", "--dataset.root", "data"], "c", tmp_path / "data"),
    ):
        assert main([*base, *spelling, "--out", out]) == 0
        saved = json.loads((tmp_path / out / "train_config.json").read_text())
        assert saved["data"]["dataset"] == str(expected)
        assert saved["run"]["out"] == str(tmp_path / out)


@pytest.mark.lerobot
@pytest.mark.slow
def test_policy_path_takes_a_hub_id_of_the_local_cache(camera_dataset, hf_home, tmp_path, capsys):
    import torch

    from arfm.policies.lerobot import LeRobotConfig, build
    from arfm.policies.lerobot.factory import pretrained_folder

    torch.manual_seed(0)
    tiny = build(LeRobotConfig(kind="smolvla", tiny=True), camera_dataset, work_dir=tmp_path / "w")
    cached = snapshot(hf_home / "hub", "model", "org/tiny_smolvla")
    tiny.save_pretrained(cached)
    assert pretrained_folder("org/tiny_smolvla") == cached
    out = tmp_path / "run"
    args = ["train", "--preset", "tiny", "--policy.type", "lerobot:smolvla", "--method", "fm",
            "--dataset", str(camera_dataset), "--steps", "1", "--batch_size", "2", "--progress", "false"]  # fmt: skip
    assert main([*args, "--policy.path", "org/tiny_smolvla", "--out", str(out)]) == 0
    saved = json.loads((out / "train_config.json").read_text())
    assert saved["lerobot"]["path"] == str(cached)  # the snapshot, commit included

    assert main([*args, "--policy.path", "org/absent", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "org/absent" in err and str(hf_home / "hub" / "models--org--absent") in err
    assert "hf download org/absent" in err and "Errno" not in err
    assert not (tmp_path / "x").exists()
