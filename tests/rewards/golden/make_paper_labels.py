"""Regenerate the golden label tables of the ``paper`` reward preset (run from the repo root).

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python -m tests.rewards.golden.make_paper_labels

The tables pin the ``paper`` preset's literal reward of docs/rewards.md
(``test_paper_preset_reproduces_the_golden_labels``: integer columns bit for bit, floats to the
last bits, which differ between CPUs). Rerunning this script on one machine must leave the files unchanged; a diff there means the
paper preset's labels changed.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pyarrow.parquet as pq

from arfm.rewards.config import LabelConfig, RewardConfig, SegmentationConfig
from arfm.rewards.labeller import label_dataset
from tests.data.builders import libero_like, metaworld_like

GOLDEN = Path(__file__).parent
# The synthetic arm rests for 4 frames (0.05 s at 80 fps): make that a sub-goal.
SEG = SegmentationConfig(pause_min_s=0.04)


def paper_config(**kwargs) -> LabelConfig:
    """The label config the golden tables were made with."""
    return LabelConfig(
        workers=1,
        progress=False,
        plots=False,
        segmentation=SEG,
        reward=RewardConfig(preset="paper"),
        **kwargs,
    )


# name -> (builder of the dataset at a path, label config)
CASES = {
    "metaworld_like": (lambda root: metaworld_like(root), paper_config()),
    "libero_like": (lambda root: libero_like(root), paper_config(success="all", gamma=0.99)),
}


def make(name: str, root: Path):
    build, cfg = CASES[name]
    return label_dataset(build(root), cfg).table.replace_schema_metadata(None)


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for name in CASES:
            pq.write_table(make(name, Path(tmp) / name), GOLDEN / f"{name}.parquet")
            print(f"wrote {GOLDEN / name}.parquet")


if __name__ == "__main__":
    main()
