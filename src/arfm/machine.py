"""The machine a measurement ran on, as a small record (:func:`describe`) kept beside what was
measured (the bench's training summaries), and as a line of text for reports
(:func:`machine_text`)."""

from __future__ import annotations

import platform
import sys
from collections.abc import Mapping
from pathlib import Path

from arfm.threads import available_cores


def cpu_model() -> str:
    """The CPU's model name (Linux: /proc/cpuinfo; elsewhere what the platform says)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def describe() -> dict:
    """cpu, cores (those this process may run on), torch_threads and gpu (empty: none) of the
    running process; torch's entries only where torch is already imported (nothing is imported
    for the record)."""
    record = {"cpu": cpu_model(), "cores": available_cores(), "torch_threads": None, "gpu": ""}
    torch = sys.modules.get("torch")
    if torch is not None:
        record["torch_threads"] = torch.get_num_threads()
        if torch.cuda.is_available():
            record["gpu"] = torch.cuda.get_device_name(0)
    return record


def machine_text(record: Mapping) -> str:
    """'2 cores of AMD EPYC 7B13, 1 torch thread, no GPU' (from :func:`describe`)."""
    cores = record["cores"]
    parts = [f"{cores} core{'s' if cores != 1 else ''} of {record['cpu']}"]
    threads = record.get("torch_threads")
    if threads is not None:
        parts.append(f"{threads} torch thread{'s' if threads != 1 else ''}")
    parts.append(f"GPU {record['gpu']}" if record.get("gpu") else "no GPU")
    return ", ".join(parts)
