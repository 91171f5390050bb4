import shutil
import subprocess
import sys

import pytest

from arfm.cli import _SUBCOMMANDS, main


def test_help_lists_the_subcommands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "usage: arfm" in out and all(
        c in out for c in ("demo", "collect", "label", "train", "eval", "bench")
    )


def test_console_script_is_installed_and_answers_help():
    exe = shutil.which("arfm") or str(__import__("pathlib").Path(sys.executable).parent / "arfm")
    result = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and "Adaptive Reinforced Flow Matching" in result.stdout


def _configs():
    """Each command's configuration classes and the fields it does not offer as an option."""
    from arfm.bench.cli import BenchAction
    from arfm.bench.config import BenchConfig
    from arfm.bench.stages import PipelineConfig
    from arfm.envs.collect import CollectConfig
    from arfm.eval.cli import EvalOptions
    from arfm.eval.config import RunnerConfig
    from arfm.eval.libero_cli import LiberoOptions
    from arfm.policies.lerobot.cli import PluginOptions
    from arfm.rewards.cli import LabelSource
    from arfm.rewards.config import LabelConfig
    from arfm.train.cli import TrainCommand
    from arfm.train.config import TrainConfig

    return {
        "demo": [(PipelineConfig, {"train"})],  # a bench unit's TrainConfig settings
        "train": [
            (TrainCommand, set()),
            (TrainConfig, {"preset", "lerobot.kind"}),
        ],  # --policy.type
        "label": [(LabelSource, set()), (LabelConfig, set())],
        "collect": [(CollectConfig, set())],
        "eval": [(EvalOptions, set()), (RunnerConfig, {"noise_std"})],  # --noise: one per sigma
        "bench": [(BenchConfig, set()), (BenchAction, set())],
        "libero": [(LiberoOptions, set())],
        "lerobot-plugin": [(PluginOptions, {"src", "dst"})],  # positional: SRC DST
    }


@pytest.mark.parametrize("command", [*_SUBCOMMANDS])
def test_every_subcommand_offers_every_field_of_its_configuration(command, capsys):
    from arfm import config as cfg_io

    with pytest.raises(SystemExit) as done:
        main([command, "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert f"usage: arfm {command}" in out
    for cls, skipped in _configs().get(command, []):
        fields = [name for name, _, _ in cfg_io.iter_leaves(cls) if name not in skipped]
        missing = [name for name in fields if f"--{name} " not in out and f"--{name}\n" not in out]
        assert not missing, f"arfm {command} --help lacks {missing}"


def test_env_reports_versions(capsys):
    assert main(["env"]) == 0
    out = capsys.readouterr().out
    assert "torch" in out and "lerobot" in out


@pytest.mark.parametrize("command", [None, *_SUBCOMMANDS])
def test_help_imports_no_torch_lerobot_or_simulator(command):
    """`arfm --help` and `arfm CMD --help` for every command answer without importing torch,
    LeRobot or MuJoCo: only the chosen command's parser is built, from settings modules that
    need none of them (benchmarks/cli_startup.py times it)."""
    argv = [command, "--help"] if command else ["--help"]
    code = (
        "import sys\n"
        "from arfm.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit as done:\n"
        "    assert done.code == 0\n"
        "print(sorted(m for m in ('torch', 'lerobot', 'mujoco', 'metaworld') if m in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1] == "[]"
    assert f"usage: arfm {command or ''}".strip() in result.stdout


def test_an_option_has_one_spelling_not_its_prefixes(capsys):
    from arfm.cli import build_parser

    argv = ["libero", "--checkpoint", "x", "--episodes", "3"]
    with pytest.raises(SystemExit):
        build_parser(argv).parse_args(argv)
    assert "unrecognized arguments: --episodes" in capsys.readouterr().err
    argv = ["libero", "--checkpoint", "x", "--episodes_per_task", "3"]
    assert build_parser(argv).parse_args(argv).episodes_per_task == 3
