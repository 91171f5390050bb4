"""Build the tables of docs/results.md and the README from the committed raw results.

    python tools/results_page.py           # rebuild, in place
    python tools/results_page.py --check   # exit 1 naming what differs; changes nothing

Three steps, each from files alone (no training, no simulation):

1. Every results folder with a recorded configuration has its tables rebuilt from its raw
   results: a folder of ``arfm bench`` (``results.json`` with its ``config``) by ``arfm bench
   --report_only`` with that configuration, the learning curve (``curve.json`` with its
   ``settings``) by ``benchmarks/learning_curve.py --report_only``. Their tables.md / curve.md
   and plots are what the code makes of the evaluation JSONs.
2. The README's headline table, results/headline.md, from the sampling protocol's run of each
   suite (HEADLINE_SOURCES).
3. Every generated region of the pages is replaced by the section of the file it names::

       <!-- table: results/perturbation-state-go/tables.md § Fraction of the oracle gap closed -->
       ...
       <!-- end table -->

   (without ``§ heading`` the whole file). The prose around the regions is written by hand; the
   numbers in the regions are the rebuilt files'. A page's ``<!-- contents -->`` region becomes
   the list of its sections (its ``##`` headings after the region, linked by their anchors).

``--check`` rebuilds into a temporary copy and compares: tests/test_results_page.py runs it, so
a committed table that is not what the code makes of the committed raw results fails CI.
"""

from __future__ import annotations

import argparse
import difflib
import functools
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from arfm.bench.presets import RECIPE

ROOT = Path(__file__).resolve().parent.parent
PAGES = (Path("docs/results.md"), Path("README.md"))
HEADLINE = Path("results/headline.md")
HEADLINE_SOURCES = {"goal": "results/sampling-goal", "object": "results/sampling-object"}
"""The sampling protocol's run per suite at the bench setting: every method of the headline."""
HEADLINE_METHODS = (RECIPE, "arfm", "rwr", "fm", "fm_oracle")
"""The recommended recipe, arfm, rwr, fm and the oracle reference."""
REGION = re.compile(
    r"^<!-- table: (?P<file>\S+?)(?: § (?P<section>.+?))? -->\n(?P<body>.*?)^<!-- end table -->$",
    re.M | re.S,
)


FROZEN = {
    "sampling-state-go-without-e": "its arms rwr-sample-episode-T1 and fm-sample-frame-T1 are "
    "not among today's sampling protocol's, so today's report would drop them",
}
"""Folders whose tables today's code no longer rebuilds, with the reason: left as committed."""


def rebuild_command(folder: Path, root: Path = ROOT) -> list[str] | None:
    """The command, run in ``root`` (the repository, or the copy --check builds in), that
    rebuilds a results folder's tables in place (None: nothing recorded, or the folder is
    FROZEN). Its paths are relative to ``root``, as the committed files record them."""
    if folder.name in FROZEN:
        return None
    if (folder / "results.json").is_file():
        config = json.loads((folder / "results.json").read_text()).get("config", {})
        if "protocol" not in config:
            return None
        from arfm import config as cfg_io
        from arfm.bench.config import BenchConfig
        from arfm.bench.provenance import command_line

        cfg = cfg_io.from_dict(BenchConfig, {**config, "out": _path(folder, root)})
        bench = shlex.split(command_line(cfg))[2:]  # the options after `arfm bench`
        return [sys.executable, "-m", "arfm", "bench", *bench, "--progress", "false",
                "--report_only", "true"]  # fmt: skip
    if (folder / "curve.json").is_file():
        settings = json.loads((folder / "curve.json").read_text())["settings"]
        argv = [sys.executable, str(ROOT / "benchmarks" / "learning_curve.py")]
        for name, value in settings.items():
            if name in ("out", "results", "report_only") or value in (None, [], False):
                continue
            if value is True:
                argv.append(f"--{name}")
            else:
                argv += [f"--{name}", _join(value) if isinstance(value, list) else str(value)]
        out = _path(folder, root)
        return [*argv, "--out", out, "--results", out, "--report_only"]
    return None


def _join(values) -> str:
    return ",".join(map(str, values))


def _path(folder: Path, root: Path) -> str:
    """As the committed files record it: relative to ``root`` where it is inside it."""
    return str(folder.relative_to(root)) if folder.is_relative_to(root) else str(folder)


def rebuild(results: Path) -> list[Path]:
    """Rebuild every folder of ``results`` that records how; returns those folders. The folders
    are independent (each command writes only its own), so they are rebuilt a few at a time."""
    from concurrent.futures import ThreadPoolExecutor

    jobs = [
        (folder, argv)
        for folder in sorted(p for p in results.iterdir() if p.is_dir())
        if (argv := rebuild_command(folder, results.parent)) is not None
    ]

    def run(job: tuple[Path, list[str]]) -> Path:
        folder, argv = job
        done = subprocess.run(argv, capture_output=True, text=True, cwd=results.parent)
        if done.returncode != 0:
            raise RuntimeError(f"rebuilding {folder} failed ({' '.join(argv)}):\n{done.stderr}")
        return folder

    with ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))) as pool:
        return list(pool.map(run, jobs))


def section(text: str, heading: str | None, where: str) -> str:
    """The lines under the markdown heading ``heading`` (to the next heading of its level or
    above), or the whole text; without the heading line and surrounding blank lines."""
    lines = text.splitlines()
    if heading is None:
        return "\n".join(lines).strip("\n")
    for i, line in enumerate(lines):
        m = re.match(r"^(#+) (.*)$", line)
        if m and m.group(2).strip() == heading:
            level, body = len(m.group(1)), []
            for rest in lines[i + 1 :]:
                h = re.match(r"^(#+) ", rest)
                if h and len(h.group(1)) <= level:
                    break
                body.append(rest)
            return "\n".join(body).strip("\n")
    raise ValueError(f"{where}: no heading {heading!r}")


def headline(root: Path) -> str | None:
    """The README's headline table from the HEADLINE_SOURCES folders under ``root``: each
    method's SR per suite, pooled over the run's noise levels and the seeds that every method
    has at all of them, its difference from fm with the seed bootstrap's interval, and the
    fraction of the oracle gap it closes (None: no source folder)."""
    from arfm.bench.report import (
        difference,
        interval_points,
        markdown_table,
        method_label,
        points,
        pool_seeds,
    )

    results, cells, notes = {}, {}, []
    for suite, folder in HEADLINE_SOURCES.items():
        evals = root / folder / "eval" / suite
        files = {  # method -> seed -> its evaluation files, one per noise level
            m: {d.name: sorted(d.glob("noise*.json")) for d in sorted((evals / m).glob("seed*"))}
            for m in HEADLINE_METHODS
        }
        noises = {p.name for by_seed in files.values() for ps in by_seed.values() for p in ps}
        seeds = [
            s for s in files["fm"]
            if all({p.name for p in files[m].get(s, [])} == noises for m in HEADLINE_METHODS)
        ]  # fmt: skip
        if not seeds:
            continue
        by = {  # method -> noise file -> {seed: result}
            m: {n: {s: json.loads((evals / m / s / n).read_text()) for s in seeds} for n in noises}
            for m in HEADLINE_METHODS
        }
        results[suite] = by
        cells[suite] = {  # method -> its SR pooled over the noise levels and seeds
            m: pool_seeds([[by[m][n][s] for n in sorted(noises)] for s in seeds]) for m in by
        }
        sigmas = ", ".join(sorted(n.removeprefix("noise").removesuffix(".json") for n in noises))
        notes.append(f"{suite}: {len(seeds)} seed(s), σ ∈ {{{sigmas}}} (`{folder}`)")
    if not results:
        return None
    header = ["method"]
    header += [f"{suite} {what}" for suite in results for what in ("SR", "− fm", "gap closed")]
    rows = []
    for m in HEADLINE_METHODS:
        row = [method_label(m) + (" (recipe)" if m == HEADLINE_METHODS[0] else "")]
        for suite, by in results.items():
            lo, hi, cell = cells[suite]["fm"].sr, cells[suite]["fm_oracle"].sr, cells[suite][m]
            d = None if m == "fm" else difference(results, [suite], m, "fm", sorted(by[m]))
            gap = f"{(cell.sr - lo) / (hi - lo):+.2f}" if hi > lo else "–"
            if hi > lo and m not in ("fm", "fm_oracle"):  # 0 and 1 by definition for those
                gap += " " + _gap_interval(results, suite, m, sorted(by[m]))
            row += [
                cell.text(),
                "–" if d is None else f"{points(d.point)} {interval_points(d.bootstrap)}",
                gap,
            ]
        rows.append(row)
    return (
        "Success rate in percent over the evaluation episodes of the seeds that all five have, "
        "95% Wilson interval, ± the standard deviation between seeds; − fm: the difference from "
        "fm in points with the 95% interval of a bootstrap over training seeds (seed k of both "
        "paired) and their episodes; gap closed: (SR − SR_fm) / (SR_fm_oracle − SR_fm), with the "
        "95% interval of a bootstrap that draws training seeds and evaluation states jointly for "
        "the three (arfm.eval.metrics.paired_state_bootstrap). "
        + "; ".join(notes)
        + ".\n\n"
        + markdown_table(header, rows)
    )


def _gap_interval(results: dict, suite: str, method: str, noises: list) -> str:
    """The paired bootstrap's 95% interval of ``method``'s gap closed, as "[lo, hi]"."""
    from arfm.bench.report import episode_matrix
    from arfm.eval.metrics import paired_state_bootstrap

    seeds = sorted(results[suite]["fm"][noises[0]])
    found = [
        episode_matrix(results, [suite], m, noises, seeds) for m in (method, "fm", "fm_oracle")
    ]
    if any(f is None for f in found) or len({tuple(f[0]) for f in found}) != 1:
        return "[–]"
    _, low, high = paired_state_bootstrap(
        [f[1] for f in found], lambda sr: (sr[0] - sr[1]) / (sr[2] - sr[1])
    )
    return f"[{low:+.2f}, {high:+.2f}]"


def write_headline(root: Path) -> None:
    text = headline(root)
    if text is not None:
        (root / HEADLINE).write_text(text)


LINK = re.compile(r"(!?\[[^\]]*\]\()([^)\s]+)(\))")
"""A markdown link or image, its target in the second group."""


def rebase_links(text: str, source: str, page: str) -> str:
    """``text`` of the file ``source`` with its relative link targets rewritten to point at the
    same files from the page ``page`` (both relative to the repository), e.g. a tables.md's
    ``![plot](sampling.png)`` as ``../results/x/sampling.png`` in docs/results.md."""

    def target(m: re.Match) -> str:
        link = m.group(2)
        if re.match(r"^([a-z][a-z0-9+.-]*:|#|/)", link):  # a URL, an anchor, an absolute path
            return m.group(0)
        moved = os.path.relpath(Path(source).parent / link, Path(page).parent)
        return f"{m.group(1)}{Path(moved).as_posix()}{m.group(3)}"

    return LINK.sub(target, text)


CONTENTS = re.compile(r"^<!-- contents -->\n.*?^<!-- end contents -->$", re.M | re.S)


def contents(page: str) -> str:
    """The page with its contents region listing the ``##`` sections that follow it."""
    links = _doc_links()
    m = CONTENTS.search(page)
    if m is None:
        return page
    after = page[m.end() :]
    entries = []
    for _, line in links.prose_lines(after):
        h = links.HEADING.match(line)
        if h and len(h.group(1)) == 2:
            entries.append(f"- [{h.group(2)}](#{links.slug(h.group(2))})")
    body = "<!-- contents -->\n" + "\n".join(entries) + "\n<!-- end contents -->"
    return page[: m.start()] + body + after


@functools.cache
def _doc_links():
    """tools/doc_links.py (the anchors GitHub gives headings), loaded from beside this file."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "doc_links", Path(__file__).with_name("doc_links.py")
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def fill(page: str, root: Path, name: str | Path = "README.md") -> str:
    """The page (its text; ``name``: its path in the repository, for its links) with every
    generated region replaced by the section it names (files under ``root``)."""

    def body(m: re.Match) -> str:
        path = root / m.group("file")
        if not path.is_file():
            raise ValueError(f"a region names {m.group('file')}, which does not exist")
        text = section(path.read_text(), m.group("section"), m.group("file"))
        text = rebase_links(text, m.group("file"), str(name))
        head = m.group(0).split("\n", 1)[0]
        return f"{head}\n{text}\n<!-- end table -->"

    return contents(REGION.sub(body, page))


def _diff(old: str, new: str, name: str) -> str:
    return "".join(
        difflib.unified_diff(
            old.splitlines(True), new.splitlines(True), f"{name} (committed)", f"{name} (built)"
        )
    )


def check() -> list[str]:
    """What differs between the committed files and what this builds (empty: nothing)."""
    problems = []
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp)
        shutil.copytree(ROOT / "results", copy / "results")
        for folder in rebuild(copy / "results"):
            for built in sorted(folder.glob("*.md")):
                committed = ROOT / built.relative_to(copy)
                if committed.name != "README.md" and committed.read_text() != built.read_text():
                    name = str(committed.relative_to(ROOT))
                    problems.append(_diff(committed.read_text(), built.read_text(), name))
        write_headline(copy)
        if (copy / HEADLINE).is_file():
            committed = (ROOT / HEADLINE).read_text() if (ROOT / HEADLINE).is_file() else ""
            if committed != (copy / HEADLINE).read_text():
                problems.append(_diff(committed, (copy / HEADLINE).read_text(), str(HEADLINE)))
        for name in PAGES:
            page = (ROOT / name).read_text()
            built = fill(page, copy, name)
            if built != page:
                problems.append(_diff(page, built, str(name)))
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="compare only; exit 1 on a difference")
    args = parser.parse_args(argv)
    if args.check:
        problems = check()
        for problem in problems:
            print(problem)
        if problems:
            print(
                f"{len(problems)} file(s) differ: run python tools/results_page.py", file=sys.stderr
            )
        return 1 if problems else 0
    for folder in rebuild(ROOT / "results"):
        print(f"rebuilt {folder.relative_to(ROOT)}")
    write_headline(ROOT)
    for name in PAGES:
        (ROOT / name).write_text(fill((ROOT / name).read_text(), ROOT, name))
        print(f"filled {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
