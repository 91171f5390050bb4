"""The configuration of `arfm resample` (:mod:`arfm.data.resample`), importable without the
data stack (numpy, pyarrow), so that ``--help`` stays fast."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

TARGET_SHARE = 0.1
"""The sampler's default target share with temperature auto (arfm train's
--data.sampling_target_share and arfm resample's): the best of the shares compared on held-out
evaluation states of both bench suites (docs/algorithm.md)."""

MAX_SCALE = 64
"""The largest scale, given or chosen by auto: the result holds about that many times the
source's frames (a larger one is most likely a typo that would fill the disk)."""


@dataclass(frozen=True)
class ResampleConfig:
    """How `arfm resample` repeats episodes (the sampler's settings are arfm train's)."""

    sampling_temperature: float | Literal["auto"] = "auto"
    """Temperature T of the sampler in units of the standardised advantage; auto: the T at which it draws from sampling_target_share of the frames (as --data.sampling_temperature auto)."""
    sampling_target_share: float = TARGET_SHARE
    """With temperature auto: the effective share of the frames, 1 / (N sum p_i^2), the sampler draws from (arfm train's --data.sampling_target_share)."""
    scale: float | Literal["auto"] = "auto"
    """Frames of the result per frame of the source (episode e appears round(scale x its rate) times); auto: the smallest whole scale whose distribution is within --tolerance of the sampler's; at most 64."""
    tolerance: float = 0.02
    """With scale auto: the largest total-variation distance allowed between the result's uniform draws and the sampler's distribution over the source's frames."""
    videos: Literal["link", "copy"] = "link"
    """link: hard-link the source's video files (copied where the file system cannot link); copy: always copy them."""

    def __post_init__(self) -> None:
        t = self.sampling_temperature
        if t != "auto" and not (isinstance(t, int | float) and t > 0 and math.isfinite(t)):
            raise ValueError(f"sampling_temperature must be auto or a positive number, got {t!r}")
        if not 0.0 < self.sampling_target_share <= 1.0:
            raise ValueError(
                f"sampling_target_share must be in (0, 1], got {self.sampling_target_share}"
            )
        s = self.scale
        if s != "auto" and not (isinstance(s, int | float) and 0 < s <= MAX_SCALE):
            raise ValueError(f"scale must be auto or a number in (0, {MAX_SCALE}], got {s!r}")
        if not 0.0 < self.tolerance < 1.0:
            raise ValueError(f"tolerance must be in (0, 1), got {self.tolerance}")
        if self.videos not in ("link", "copy"):
            raise ValueError(f"videos must be link or copy, got {self.videos!r}")
