"""Check the relative links of the project's markdown pages: every linked file exists, and every
``#anchor`` names a heading of the page it points at.

    python tools/doc_links.py      # prints each broken link as FILE:LINE: TARGET (why); exit 1

Anchors are GitHub's: a heading's text lower-cased, with inline code marks, punctuation and
symbols dropped (letters of any script, digits, ``-`` and ``_`` kept) and spaces made ``-``; a
heading that repeats gets ``-1``, ``-2``, ... Links inside code blocks and inline code are not
links. URLs (``https:``, ``mailto:``) are not checked: nothing here reaches a network.
"""

from __future__ import annotations

import re
import sys
import unicodedata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAGES = ("README.md", "CHANGELOG.md", "docs/*.md", "results/**/README.md", "benchmarks/README.md")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


def slug(heading: str) -> str:
    """GitHub's anchor of a heading's text (without the numbering of a repeated heading)."""
    text = re.sub(r"<[^>]+>", "", heading).strip().lower()
    kept = []
    for ch in text:
        kind = unicodedata.category(ch)
        if ch in "-_" or kind[0] in "LN" or kind == "Mn":
            kept.append(ch)
        elif ch == " ":
            kept.append("-")
    return "".join(kept)


def prose_lines(text: str):
    """(line number, line) of the lines outside fenced code blocks."""
    fence = None
    for number, line in enumerate(text.splitlines(), 1):
        stripped = line.lstrip()
        marker = re.match(r"(`{3,}|~{3,})", stripped)
        if marker:
            if fence is None:
                fence = marker.group(1)[0]
            elif stripped.startswith(fence * 3):
                fence = None
            continue
        if fence is None:
            yield number, line


def anchors(text: str) -> set[str]:
    """Every anchor the page's headings give, repeats numbered as GitHub numbers them."""
    seen: dict[str, int] = {}
    out = set()
    for _, line in prose_lines(text):
        m = HEADING.match(line)
        if not m:
            continue
        base = slug(m.group(2))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def links(text: str):
    """(line number, target) of every link outside code."""
    for number, line in prose_lines(text):
        without_code = re.sub(r"`[^`]*`", "", line)
        for m in LINK.finditer(without_code):
            yield number, m.group(1)


def broken(root: Path = ROOT) -> list[str]:
    """``FILE:LINE: TARGET (why)`` for every broken relative link of the pages under ``root``."""
    pages = sorted({p for pattern in PAGES for p in root.glob(pattern) if p.is_file()})
    cache: dict[Path, set[str]] = {}
    problems = []
    for page in pages:
        for number, target in links(page.read_text()):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):
                continue  # a URL
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            where = f"{page.relative_to(root)}:{number}: {target}"
            if not dest.exists():
                problems.append(f"{where} (no such file)")
                continue
            if anchor and dest.suffix == ".md":
                if dest not in cache:
                    cache[dest] = anchors(dest.read_text())
                if anchor not in cache[dest]:
                    problems.append(f"{where} (no heading with that anchor)")
    return problems


def main() -> int:
    problems = broken()
    for problem in problems:
        print(problem)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
