"""The paper's image augmentation (docs/benchmark.md), per sample and vectorised, driven by an explicit generator.

brightness and contrast in [0.8, 1.2], saturation in [0.5, 1.5], hue in [-0.05, 0.05] (turns),
sharpness in [0.5, 1.5]; the same definitions as torchvision's ``adjust_*`` functions (tested
against them), but with a different factor for every image of the batch. Images: float
[B, 3, S, S] in [0, 1]; every camera of a sample gets that sample's factors.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class AugmentRanges:
    brightness: tuple[float, float] = (0.8, 1.2)
    contrast: tuple[float, float] = (0.8, 1.2)
    saturation: tuple[float, float] = (0.5, 1.5)
    hue: tuple[float, float] = (-0.05, 0.05)
    sharpness: tuple[float, float] = (0.5, 1.5)


def _gray(img: torch.Tensor) -> torch.Tensor:
    r, g, b = img.unbind(1)
    return (0.2989 * r + 0.587 * g + 0.114 * b).unsqueeze(1)


def _blend(a: torch.Tensor, b: torch.Tensor, ratio: torch.Tensor) -> torch.Tensor:
    """ratio * a + (1 - ratio) * b, clamped to [0, 1]; ratio [B]."""
    r = ratio.reshape(-1, 1, 1, 1)
    return (r * a + (1 - r) * b).clamp(0, 1)


def adjust_brightness(img, factor):
    return _blend(img, torch.zeros_like(img), factor)


def adjust_contrast(img, factor):
    mean = _gray(img).mean(dim=(1, 2, 3), keepdim=True)
    return _blend(img, mean.expand_as(img), factor)


def adjust_saturation(img, factor):
    return _blend(img, _gray(img).expand_as(img), factor)


def adjust_sharpness(img, factor):
    """Blend with a 3x3 smoothed image (centre weight 5 of 13), borders kept, as torchvision."""
    kernel = torch.ones(3, 3, dtype=img.dtype, device=img.device)
    kernel[1, 1] = 5.0
    kernel = (kernel / kernel.sum()).expand(3, 1, 3, 3)
    blurred = F.conv2d(img, kernel, groups=3).clamp(0, 1)
    degenerate = img.clone()
    degenerate[..., 1:-1, 1:-1] = blurred
    return _blend(img, degenerate, factor)


def _rgb_to_hsv(img):
    r, g, b = img.unbind(1)
    maxc, _ = img.max(dim=1)
    minc, _ = img.min(dim=1)
    eqc = maxc == minc
    cr = maxc - minc
    ones = torch.ones_like(maxc)
    s = cr / torch.where(eqc, ones, maxc)
    cr_div = torch.where(eqc, ones, cr)
    rc, gc, bc = (maxc - r) / cr_div, (maxc - g) / cr_div, (maxc - b) / cr_div
    hr = (maxc == r) * (bc - gc)
    hg = ((maxc == g) & (maxc != r)) * (2.0 + rc - bc)
    hb = ((maxc != g) & (maxc != r)) * (4.0 + gc - rc)
    h = torch.fmod((hr + hg + hb) / 6.0 + 1.0, 1.0)
    return h, s, maxc


def _hsv_to_rgb(h, s, v):
    i = torch.floor(h * 6.0)
    f = h * 6.0 - i
    i = i.to(torch.int64) % 6
    p = (v * (1 - s)).clamp(0, 1)
    q = (v * (1 - s * f)).clamp(0, 1)
    t = (v * (1 - s * (1 - f))).clamp(0, 1)
    choices = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)]
    out = torch.zeros(h.shape[0], 3, *h.shape[1:], dtype=v.dtype, device=v.device)
    for k, (rr, gg, bb) in enumerate(choices):
        m = (i == k).unsqueeze(1)
        out = torch.where(m, torch.stack([rr, gg, bb], dim=1), out)
    return out


def adjust_hue(img, shift):
    """Rotate the hue by ``shift`` [B] turns."""
    h, s, v = _rgb_to_hsv(img)
    h = torch.remainder(h + shift.reshape(-1, 1, 1), 1.0)
    return _hsv_to_rgb(h, s, v)


def draw_factors(batch: int, generator: torch.Generator, ranges: AugmentRanges = AugmentRanges()):
    """One factor per sample for each adjustment, uniform in its range: name -> [B]."""
    out = {}
    for name in ("brightness", "contrast", "saturation", "hue", "sharpness"):
        lo, hi = getattr(ranges, name)
        out[name] = lo + (hi - lo) * torch.rand(batch, generator=generator)
    return out


def augment(img: torch.Tensor, factors: dict[str, torch.Tensor]) -> torch.Tensor:
    """Apply the adjustments in a fixed order; ``factors`` from :func:`draw_factors`."""
    f = {k: v.to(img.device, img.dtype) for k, v in factors.items()}
    img = adjust_brightness(img, f["brightness"])
    img = adjust_contrast(img, f["contrast"])
    img = adjust_saturation(img, f["saturation"])
    img = adjust_hue(img, f["hue"])
    return adjust_sharpness(img, f["sharpness"])
