"""Global-batch statistics under torch.distributed (docs/algorithm.md), in 2 CPU processes over gloo."""

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from arfm.core.lam_auto import LamCalibrator
from arfm.core.reduce import weighted_loss
from arfm.core.weights import arfm_weights, fixed_alpha_weights, uniform_weights

pytestmark = [pytest.mark.distributed, pytest.mark.slow]

SPLIT = (5, 11)  # uneven local batches: the statistics must still be those of all 16


def _global_batch():
    gen = torch.Generator().manual_seed(11)
    adv = torch.randn(16, generator=gen, dtype=torch.float64)
    x = torch.randn(16, 3, generator=gen, dtype=torch.float64)
    y = torch.randn(16, generator=gen, dtype=torch.float64)
    theta = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)
    return adv, x, y, theta


def _step(adv, x, y, theta):
    """Weights and the gradient of the weighted loss of a linear model, for one (local) batch."""
    theta = theta.clone().requires_grad_(True)
    losses = (x @ theta - y).square()
    w, stats = arfm_weights(adv, losses, lam=5e-2)
    weighted_loss(losses, w).backward()
    # lam auto: three steps of running statistics, each batch's moments global.
    calibrator = LamCalibrator(0.8, 0.9)
    for s in range(3):
        w_auto, auto = arfm_weights(
            adv * (1 + s), losses.detach() * (1 + s / 2), calibrator=calibrator, lam="auto"
        )
    return {
        "auto_weights": w_auto,
        "auto_stats": auto,
        "weights": w,
        "stats": stats,
        "grad": theta.grad,
        "uniform": uniform_weights(losses),
        "rwr": fixed_alpha_weights(adv, 1.0),
    }


def _worker(rank, world, init_file, out_dir):
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    try:
        adv, x, y, theta = _global_batch()
        start = sum(SPLIT[:rank])
        sl = slice(start, start + SPLIT[rank])
        result = _step(adv[sl], x[sl], y[sl], theta)
        # What DDP does to gradients: the average over processes.
        dist.all_reduce(result["grad"], op=dist.ReduceOp.SUM)
        result["grad"] /= world
        torch.save(result, f"{out_dir}/rank{rank}.pt")
    finally:
        dist.destroy_process_group()


def test_two_processes_give_the_single_process_weights_on_the_concatenated_batch(tmp_path):
    mp.spawn(_worker, args=(2, str(tmp_path / "init"), str(tmp_path)), nprocs=2, join=True)
    parts = [torch.load(tmp_path / f"rank{r}.pt") for r in range(2)]
    single = _step(*_global_batch())

    for key in ("weights", "uniform", "rwr", "auto_weights"):
        torch.testing.assert_close(
            torch.cat([p[key] for p in parts]), single[key], rtol=1e-12, atol=1e-15
        )
    for part in parts:
        for group in ("stats", "auto_stats"):
            for name, value in single[group].items():
                torch.testing.assert_close(part[group][name], value, rtol=1e-12, atol=1e-15)
        # With the world-size factor in weighted_loss, averaged gradients are the global ones.
        torch.testing.assert_close(part["grad"], single["grad"], rtol=1e-12, atol=1e-15)
