"""The markdown pages' relative links reach their files and headings (tools/doc_links.py)."""

from tests.scripts import load_script


def _tool():
    return load_script("tools/doc_links.py")


def test_anchors_are_githubs():
    tool = _tool()
    # headings of this project's pages and the anchors their links use
    assert (
        tool.slug("Action perturbation at the bench setting: every method on `goal` and `object`")
        == "action-perturbation-at-the-bench-setting-every-method-on-goal-and-object"
    )
    assert tool.slug("`arfm demo`: what `make demo` runs") == "arfm-demo-what-make-demo-runs"
    assert tool.slug("λ auto on the bench data") == "λ-auto-on-the-bench-data"
    assert tool.slug("The sampler's target share") == "the-samplers-target-share"
    assert tool.slug("Continual learning: `G20>G10+O10`") == "continual-learning-g20g10o10"
    assert tool.slug("snake_case and a-hyphen") == "snake_case-and-a-hyphen"
    page = "# Top\n\n## Same\n\n```\n## Not a heading\n```\n\n## Same\n\n### Same\n"
    assert tool.anchors(page) == {"top", "same", "same-1", "same-2"}


def test_broken_links_are_named_and_code_is_not_read(tmp_path):
    tool = _tool()
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "other.md").write_text("# Other\n\n## Part two\n")
    (tmp_path / "README.md").write_text(
        "[ok](docs/other.md#part-two) [gone](docs/missing.md) [bad](docs/other.md#part-three)\n"
        "[web](https://example.org/x#y) [here](#readme) `[code](nowhere.md)`\n"
        "\n```\n[fenced](nowhere.md)\n```\n\n# Readme\n"
    )
    assert tool.broken(tmp_path) == [
        "README.md:1: docs/missing.md (no such file)",
        "README.md:1: docs/other.md#part-three (no heading with that anchor)",
    ]


def test_the_projects_pages_have_no_broken_link():
    problems = _tool().broken()
    assert not problems, "\n".join(problems)
