import json

import pytest

from arfm.cli import main
from arfm.data.labels import LABELS_FILE, SUMMARY_FILE, LabelTable

pytestmark = pytest.mark.lerobot


def test_label_help_lists_every_labelling_option(capsys):
    with pytest.raises(SystemExit):
        main(["label", "--help"])
    out = capsys.readouterr().out
    for option in (
        "--dataset", "--repo_id", "--camera_main", "--camera_wrist", "--joints", "--gamma",
        "--rtg_normalization", "--group", "--standardize", "--workers", "--reward.k_mse",
        "--reward.preset", "costliest",
        "--segmentation.pause_min_s", "--success_file", "--allow_missing", "--reward.image_size",
    ):  # fmt: skip
        assert option in out, option


def test_label_command_writes_labels_summary_and_plots(libero_copy, capsys):
    argv = ["label", "--dataset", str(libero_copy), "--workers", "1", "--progress", "false"]
    argv += ["--group", "all", "--standardize", "false", "--success", "all", "--gamma", "0.99"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "labelled 48 frames of 3 episodes (libero layout)" in out
    assert "preset default: dataset scales joint_vel" in out
    # Its last lines: the ranking figures (undefined here: no profiles, no failure, one length).
    assert out.rstrip().splitlines()[-1] == (
        "mean over tasks: rho_rank n/a, AUC_success n/a, rho(length|success) n/a"
    )
    assert not [
        line for line in out.splitlines() if line.rstrip().endswith(":") and "ranking" not in line
    ]
    summary = json.loads((libero_copy / SUMMARY_FILE).read_text())
    assert summary["config"]["group"] == "all" and summary["config"]["standardize"] is False
    assert summary["config"]["gamma"] == 0.99 and summary["components"]["missing"] == {}
    assert (libero_copy / LABELS_FILE).is_file() and (
        libero_copy / "arfm_plots" / "components.png"
    ).is_file()
    assert len(LabelTable.load(libero_copy)) == 48


def test_label_command_reports_bad_input_and_writes_nothing(libero_copy, capsys):
    argv = ["label", "--dataset", str(libero_copy), "--workers", "1", "--progress", "false"]
    assert main([*argv, "--camera_main", "observation.images.nope"]) == 2
    assert "unknown key 'observation.images.nope'" in capsys.readouterr().err
    assert not (libero_copy / LABELS_FILE).exists()


@pytest.mark.parametrize("spelling", ["--dataset.repo_id", "--repo_id"])
def test_repo_id_finds_a_local_dataset(libero_copy, monkeypatch, capsys, spelling):
    monkeypatch.setenv("HF_LEROBOT_HOME", str(libero_copy.parent))
    argv = ["label", spelling, libero_copy.name, "--workers", "1", "--progress", "false"]
    assert main([*argv, "--plots", "false"]) == 0
    assert (libero_copy / LABELS_FILE).is_file()


def test_a_repo_id_not_on_disk_names_where_it_looked(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.delenv("HF_LEROBOT_HOME", raising=False)
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    assert main(["label", "--dataset.repo_id", "me/so100_pick", "--progress", "false"]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "hf" / "lerobot" / "me" / "so100_pick") in err
    assert "hf download me/so100_pick --repo-type dataset" in err
    assert "Errno" not in err


def test_label_refuses_a_busy_dataset_before_labelling(libero_copy, capsys):
    from arfm.locks import lock_path
    from tests.lock_holder import held_by_another_process

    argv = ["label", "--dataset", str(libero_copy), "--workers", "1", "--progress", "false"]
    with held_by_another_process(libero_copy, "arfm collect", file=True) as pid:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert f"pid {pid}" in err and "arfm collect" in err
        assert not (libero_copy / LABELS_FILE).exists()
    assert lock_path(libero_copy, file=True).parent == libero_copy.parent
    assert main(["label"]) == 2 and "give --dataset.root" in capsys.readouterr().err
