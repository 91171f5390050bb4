"""docs/results.md's tables are what tools/results_page.py builds from the committed results."""

import pytest

from tests.scripts import load_script


def _tool():
    return load_script("tools/results_page.py")


TABLES = """# arfm bench: x

## Multi-task

| a |
|---|
| 1 |

### goal: per noise level

| b |
|---|
| 2 |

## Differences

| c |
|---|
| 3 |
"""


def test_a_region_gets_the_section_it_names_and_only_it(tmp_path):
    tool = _tool()
    (tmp_path / "results" / "x").mkdir(parents=True)
    (tmp_path / "results" / "x" / "tables.md").write_text(TABLES)
    page = (
        "prose\n\n<!-- table: results/x/tables.md § Multi-task -->\n| stale |\n<!-- end table -->\n"
        "\nmore prose\n<!-- table: results/x/tables.md § Differences -->\n<!-- end table -->\n"
    )
    built = tool.fill(page, tmp_path)
    # a section runs to the next heading of its level: the ### below it belongs to it
    assert built.split("§ Multi-task -->\n")[1].split("\n<!-- end table -->")[0] == (
        "| a |\n|---|\n| 1 |\n\n### goal: per noise level\n\n| b |\n|---|\n| 2 |"
    )
    assert "§ Differences -->\n| c |\n|---|\n| 3 |\n<!-- end table -->" in built
    assert built.startswith("prose\n\n") and "\nmore prose\n" in built and "stale" not in built
    assert tool.fill(built, tmp_path) == built  # building twice changes nothing
    whole = tool.fill("<!-- table: results/x/tables.md -->\n<!-- end table -->", tmp_path)
    assert whole == f"<!-- table: results/x/tables.md -->\n{TABLES.strip()}\n<!-- end table -->"


def test_a_regions_relative_links_point_at_the_same_files_from_the_page(tmp_path):
    tool = _tool()
    (tmp_path / "results" / "x").mkdir(parents=True)
    (tmp_path / "results" / "x" / "tables.md").write_text(
        "![plot](sampling.png) [up](../y/curve.md) [web](https://a.b/c) [here](#top)\n"
    )
    region = "<!-- table: results/x/tables.md -->\n<!-- end table -->"
    built = tool.fill(region, tmp_path, "docs/results.md")
    assert "![plot](../results/x/sampling.png)" in built
    assert "[up](../results/y/curve.md)" in built
    assert "[web](https://a.b/c) [here](#top)" in built
    assert "![plot](results/x/sampling.png)" in tool.fill(region, tmp_path, "README.md")
    assert tool.fill(built, tmp_path, "docs/results.md") == built


def test_the_contents_list_the_sections_after_it_by_their_anchors():
    tool = _tool()
    page = (
        "# Results\n\n<!-- contents -->\n- stale\n<!-- end contents -->\n\n## One: `a`\n\n"
        "### Not listed\n\n```\n## Not a heading\n```\n\n## Two's\n"
    )
    built = tool.contents(page)
    assert built == page.replace("- stale\n", "- [One: `a`](#one-a)\n- [Two's](#twos)\n")
    assert tool.contents(built) == built
    assert tool.contents("no region\n## A\n") == "no region\n## A\n"


def test_a_region_naming_a_missing_section_or_file_is_an_error(tmp_path):
    tool = _tool()
    (tmp_path / "results" / "x").mkdir(parents=True)
    (tmp_path / "results" / "x" / "tables.md").write_text(TABLES)
    with pytest.raises(ValueError, match="no heading 'Ablation'"):
        tool.fill("<!-- table: results/x/tables.md § Ablation -->\n<!-- end table -->", tmp_path)
    with pytest.raises(ValueError, match=r"results/y/tables\.md, which does not exist"):
        tool.fill("<!-- table: results/y/tables.md -->\n<!-- end table -->", tmp_path)


def test_a_bench_folder_is_rebuilt_with_the_configuration_it_recorded(tmp_path):
    import json

    tool = _tool()
    folder = tmp_path / "f"
    folder.mkdir()
    config = {
        "protocol": "continual", "preset": "state-lgo", "seeds": [0, 1, 2],
        "methods": ["fm", "arfm"], "suite": None, "sequences": ["G20>G10+O10"], "arms": [],
        "lam": None, "target_ess": 0.8, "progress": False,
    }  # fmt: skip
    (folder / "results.json").write_text(json.dumps({"config": config}))
    argv = tool.rebuild_command(folder)
    assert argv[1:5] == ["-m", "arfm", "bench", "--protocol"]
    flags = dict(zip(argv[4::2], argv[5::2], strict=False))
    assert flags["--sequences"] == "G20>G10+O10" and flags["--methods"] == "fm,arfm"
    assert flags["--seeds"] == "0,1,2" and flags["--progress"] == "false"
    assert (
        "--suite" not in flags and "--lam" not in flags and argv[-2:] == ["--report_only", "true"]
    )
    assert "--target_ess" not in flags  # the preset's: the command the report records
    # run in the root it is given, with --out relative to it (so a report records results/...)
    relative = tool.rebuild_command(folder, tmp_path)
    assert relative[relative.index("--out") + 1] == "f"
    assert tool.rebuild_command(tmp_path) is None  # nothing recorded: not rebuilt


@pytest.mark.slow
def test_the_committed_tables_and_page_are_what_the_tool_builds():
    problems = _tool().check()
    assert not problems, "\n".join(problems) + "\nrun: python tools/results_page.py"


def test_the_headline_pools_the_seeds_every_method_has_and_gives_the_gap_closed(tmp_path):
    import json

    tool = _tool()
    evals = tmp_path / "results" / "sampling-object" / "eval" / "object"
    sr = {"fm_adv": 0.8, "arfm": 0.5, "rwr": 0.4, "fm": 0.2, "fm_oracle": 0.7}
    for method, p in sr.items():
        for seed in ("seed0", "seed1"):
            if method == "rwr" and seed == "seed1":
                continue  # a seed one method lacks is left out for all
            for noise in ("noise0.json", "noise0.2.json"):
                path = evals / method / seed / noise
                path.parent.mkdir(parents=True, exist_ok=True)
                k = round(10 * p)
                tasks = {"t": {"successes": [True] * k + [False] * (10 - k)}}
                path.write_text(json.dumps({"eval/tasks": tasks}))
    assert tool.headline(tmp_path / "nowhere") is None
    text = tool.headline(tmp_path)
    assert "object: 1 seed(s), σ ∈ {0, 0.2} (`results/sampling-object`)" in text
    rows = {r.split(" | ")[0].lstrip("| "): r for r in text.splitlines() if r.startswith("| ")}
    assert list(rows) == [
        "method",
        "fm_adv (recipe)",
        "arfm",
        "rwr",
        "fm",
        "fm_oracle (oracle filter)",
    ]
    assert rows["fm_adv (recipe)"].startswith("| fm_adv (recipe) | 80.0 [")
    # (0.8 - 0.2) / (0.7 - 0.2), with the paired seeds-and-states bootstrap's interval over the
    # 20 states (10 episodes at each noise level) of seed 0
    from arfm.eval.metrics import paired_state_bootstrap

    def outcomes(p):
        k = round(10 * p)
        return [[1] * k + [0] * (10 - k) + [1] * k + [0] * (10 - k)]

    _, g_low, g_high = paired_state_bootstrap(
        [outcomes(sr[m]) for m in ("fm_adv", "fm", "fm_oracle")],
        lambda x: (x[0] - x[1]) / (x[2] - x[1]),
    )
    assert rows["fm_adv (recipe)"].endswith(f"| +1.20 [{g_low:+.2f}, {g_high:+.2f}] |")
    assert g_low < 1.2 < g_high
    assert "| +0.60 [" in rows["arfm"] and rows["fm"].endswith("| – | +0.00 |")
    assert rows["fm_oracle (oracle filter)"].endswith("| +1.00 |")
    # − fm: the seed bootstrap's difference over seed 0 (the seed all have), both noise levels
    from arfm.bench.report import points
    from arfm.eval.metrics import seed_bootstrap_difference

    point, low, high = seed_bootstrap_difference([(16, 20)], [(4, 20)])
    assert f"| +60.0 [{points(low)}, {points(high)}] |" in rows["fm_adv (recipe)"]
    assert point == pytest.approx(0.6) and low < 0.6 < high
    assert "goal" not in rows["method"]  # a suite without its folder is left out
