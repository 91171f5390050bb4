"""What ARFM's weighting costs: solver times and the overhead on a training step, in one run.

    .venv/bin/python benchmarks/core_overhead.py [--device cpu|cuda] [--threads 2]

1. Time of ``solve_alpha`` and ``arfm_weights`` (fixed lambda and ``lam="auto"``) for B in
   {16, 256, 4096} (eager; with ``--compile`` also ``solve_alpha`` under ``torch.compile``).
2. A synthetic flow-matching training step (an MLP velocity field on [B, H, D_a] chunks, AdamW)
   with ARFM weighting (fixed lambda, and lam auto) versus the same step with a plain mean,
   interleaved so that all see the same machine state; ratios of medians are printed (target
   <= 1.02 for arfm / fm, and auto / fixed).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from arfm.core import arfm_weights, per_sample_mse, solve_alpha, weighted_loss
from arfm.core.flow import interpolate, sample_time, target_velocity
from arfm.core.lam_auto import LamCalibrator


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def time_call(fn, device, repeats: int, warmup: int = 10) -> float:
    """Median seconds per call over ``repeats`` calls."""
    for _ in range(warmup):
        fn()
    _sync(device)
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


class VelocityMLP(torch.nn.Module):
    """A stand-in for a flow policy: v(x_t, t, obs) for chunks [B, H, D_a]."""

    def __init__(self, horizon: int, action_dim: int, obs_dim: int, width: int):
        super().__init__()
        d_in = horizon * action_dim + obs_dim + 1
        self.net = torch.nn.Sequential(
            torch.nn.Linear(d_in, width),
            torch.nn.GELU(),
            torch.nn.Linear(width, width),
            torch.nn.GELU(),
            torch.nn.Linear(width, width),
            torch.nn.GELU(),
            torch.nn.Linear(width, horizon * action_dim),
        )
        self.shape = (horizon, action_dim)

    def forward(self, x_t, t, obs):
        flat = torch.cat([x_t.flatten(1), t[:, None], obs], dim=1)
        return self.net(flat).reshape(-1, *self.shape)


def make_step(model, opt, batch, method: str):
    actions, obs, adv = batch
    calibrator = LamCalibrator().to(actions.device)

    def step():
        noise = torch.randn_like(actions)
        t = sample_time(actions.shape[0], device=actions.device)
        v = model(interpolate(actions, noise, t), t, obs)
        per_sample = per_sample_mse(v, target_velocity(actions, noise))
        if method == "arfm":
            w, _ = arfm_weights(adv, per_sample, lam=5e-2, check_finite=False)
            loss = weighted_loss(per_sample, w)
        elif method == "arfm_auto":
            w, _ = arfm_weights(
                adv, per_sample, lam="auto", calibrator=calibrator, check_finite=False
            )
            loss = weighted_loss(per_sample, w)
        else:
            loss = per_sample.mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads (CPU)")
    parser.add_argument("--repeats", type=int, default=200, help="timed calls per solver case")
    parser.add_argument("--steps", type=int, default=60, help="timed steps per method and round")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds fm/arfm")
    parser.add_argument("--batch", type=int, default=64, help="batch of the synthetic step")
    parser.add_argument("--width", type=int, default=1024, help="MLP width of the synthetic step")
    parser.add_argument("--compile", action="store_true", help="also time the compiled solver")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(f"device: {device} ({name}), torch {torch.__version__}, threads {args.threads}")

    print("\n1. solver time per call (median)")
    print(
        f"{'B':>6} {'solve_alpha':>14} {'arfm_weights':>14} {'lam auto':>12}"
        + (f" {'compiled':>12}" if args.compile else "")
    )
    for b in (16, 256, 4096):
        adv = torch.randn(b, device=device)
        losses = torch.rand(b, device=device)
        t_solve = time_call(
            lambda adv=adv, losses=losses: solve_alpha(adv, losses, check_finite=False),
            device,
            args.repeats,
        )
        t_weights = time_call(
            lambda adv=adv, losses=losses: arfm_weights(adv, losses, check_finite=False),
            device,
            args.repeats,
        )
        cal = LamCalibrator().to(device)
        t_auto = time_call(
            lambda adv=adv, losses=losses, cal=cal: arfm_weights(
                adv, losses, lam="auto", calibrator=cal, check_finite=False
            ),
            device,
            args.repeats,
        )
        line = (
            f"{b:>6} {t_solve * 1e6:>11.0f} us {t_weights * 1e6:>11.0f} us {t_auto * 1e6:>9.0f} us"
        )
        if args.compile:
            compiled = torch.compile(solve_alpha, fullgraph=True)
            t_c = time_call(
                lambda adv=adv, losses=losses, c=compiled: c(adv, losses, check_finite=False),
                device,
                args.repeats,
            )
            line += f" {t_c * 1e6:>9.0f} us"
        print(line)

    horizon, action_dim, obs_dim = 50, 4, 39
    torch.manual_seed(0)
    batch = (
        torch.randn(args.batch, horizon, action_dim, device=device),
        torch.randn(args.batch, obs_dim, device=device),
        torch.randn(args.batch, device=device),
    )
    steps = {}
    methods = ("fm", "arfm", "arfm_auto")
    for method in methods:
        torch.manual_seed(0)
        model = VelocityMLP(horizon, action_dim, obs_dim, args.width).to(device)
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.9, 0.95), weight_decay=1e-10)
        steps[method] = make_step(model, opt, batch, method)
    n_params = sum(p.numel() for p in model.parameters())
    times = {m: [] for m in methods}
    for _ in range(args.rounds):
        for method in methods:
            times[method].append(time_call(steps[method], device, args.steps, warmup=5))
    fm, arfm, auto = (statistics.median(times[m]) for m in methods)
    print(
        f"\n2. synthetic training step: MLP {n_params / 1e6:.1f}M params, batch {args.batch}, "
        f"chunk [{horizon}, {action_dim}]"
    )
    print(f"   fm   (plain mean)     {fm * 1e3:8.2f} ms/step")
    print(f"   arfm (adaptive alpha) {arfm * 1e3:8.2f} ms/step")
    print(f"   arfm, lam auto        {auto * 1e3:8.2f} ms/step")
    print(f"   ratio arfm / fm       {arfm / fm:8.3f}   (target <= 1.02)")
    print(f"   ratio auto / fixed    {auto / arfm:8.3f}   (target <= 1.02)")


if __name__ == "__main__":
    main()
