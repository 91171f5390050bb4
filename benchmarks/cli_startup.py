"""How long `arfm --help` and `arfm CMD --help` take, as a ratio to a bare interpreter start.

    .venv/bin/python benchmarks/cli_startup.py [--runs 7]

Every command's help is timed as a whole process (``python -m arfm CMD --help``), interleaved
with ``python -c pass`` and with ``python -c "import torch"`` so that all three see the same
machine state; the medians and the ratios to ``python -c pass`` are printed. A help that loads
torch costs about the ``import torch`` line; tests/test_cli.py checks that none does.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

from arfm.cli import _SUBCOMMANDS


def seconds(argv: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=7, help="runs of each command (median reported)")
    args = p.parse_args()
    py = sys.executable
    cases = {
        "python -c pass": [py, "-c", "pass"],
        "python -c 'import torch'": [py, "-c", "import torch"],
        "arfm --help": [py, "-m", "arfm", "--help"],
        **{f"arfm {c} --help": [py, "-m", "arfm", c, "--help"] for c in _SUBCOMMANDS},
    }
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.runs):
        for name, argv in cases.items():  # interleaved: a drifting machine affects all alike
            times[name].append(seconds(argv))
    base = statistics.median(times["python -c pass"])
    print(f"{'command':34s} {'median s':>9s} {'/ pass':>8s}")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"{name:34s} {med:9.3f} {med / base:8.1f}")


if __name__ == "__main__":
    main()
