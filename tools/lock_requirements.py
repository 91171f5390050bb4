"""Pin every dependency of arfm: resolve pyproject.toml's dependencies (bench and dev extras) to the
newest versions they allow and write them all to requirements.lock, the pip constraints that
`make test` and `make demo` install with. Run it through `make lock`, then `make test`.

    .venv/bin/python tools/lock_requirements.py [--out requirements.lock] [--keep]

``--keep`` resolves with the current lock as constraints (checks that it still resolves, and
adds what a new dependency needs) instead of taking the newest versions.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

HEAD = """# Every package `make test` and `make demo` install, at the versions tested (pip constraints).
# Refresh after changing pyproject.toml's dependencies: `make lock` (then run `make test`).
# Python 3.12, Linux x86-64.

"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="requirements.lock")
    parser.add_argument("--keep", action="store_true")
    args = parser.parse_args()
    root = Path(__file__).resolve().parent.parent
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        cmd = [sys.executable, "-m", "pip", "install", "-q", "--dry-run", "--ignore-installed",
               "--report", str(report), "-e", f"{root}[bench,dev]"]  # fmt: skip
        if args.keep:
            cmd += ["-c", str(root / "requirements.lock")]
        subprocess.run(cmd, check=True)
        install = json.loads(report.read_text())["install"]
    pins = sorted(
        (i["metadata"]["name"].lower(), i["metadata"]["version"])
        for i in install
        if i["metadata"]["name"].lower() != "arfm"
    )
    text = HEAD + "".join(f"{name}=={version}\n" for name, version in pins)
    out = Path(args.out)
    tmp_out = out.with_name(f".{out.name}.tmp")
    tmp_out.write_text(text)
    tmp_out.replace(out)
    print(f"wrote {out}: {len(pins)} packages")
    return 0


if __name__ == "__main__":
    sys.exit(main())
