"""Trainings sharing a machine: PyTorch's default thread count against arfm's choice.

    .venv/bin/python benchmarks/threads.py [--steps 150] [--preset demo]

Runs pi0_mini training steps (fm, the preset's model and batch, random data) in separate
processes, in four scenarios, and prints each process's median step time and the total
throughput (steps/s of all processes together):

1. one process alone, PyTorch's default (one thread per core);
2. two processes side by side, both with the default;
3. two side by side with arfm's choice (``arfm.threads.configure_threads``: the second starts
   after the first has claimed its threads and takes what is left);

Every process builds its model and warms up first; then all time their steps together.
4. two side by side with one thread each (``--run.threads 1``).

Run it on an otherwise idle machine: the scenarios are only comparable with each other.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

WORKER = "--worker"


def worker(preset: str, steps: int, threads: str) -> None:
    import torch

    from arfm.core.reduce import weighted_loss
    from arfm.objectives import FlowMatching
    from arfm.policies.pi0_mini import Pi0Mini
    from arfm.threads import configure_threads
    from arfm.train.optim import build_optimizer
    from arfm.train.presets import get_preset

    if threads == "auto":
        n = configure_threads()
    elif threads == "default":
        n = torch.get_num_threads()
    else:
        n = configure_threads(int(threads))
    print(json.dumps({"claimed": True, "threads": n}), flush=True)
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from train import fake_batch

    cfg = get_preset(preset)
    torch.manual_seed(0)
    policy = Pi0Mini(cfg.policy)
    opt = build_optimizer(policy.parameters(), cfg.optim)
    gen = torch.Generator().manual_seed(0)
    b = cfg.data.batch_size
    batch = fake_batch(cfg.policy, b, "cpu", gen)
    noise = torch.randn(b, cfg.policy.horizon, cfg.policy.action_dim, generator=gen)
    t = torch.rand(b, generator=gen)
    objective = FlowMatching()

    def step() -> None:
        per_sample = policy(batch, noise=noise, time=t).per_sample
        w, _ = objective.weights(per_sample.detach(), None)
        opt.zero_grad(set_to_none=True)
        weighted_loss(per_sample, w).backward()
        opt.step()

    for _ in range(5):  # warm-up, then wait until every process is ready: all time together
        step()
    print(json.dumps({"ready": True}), flush=True)
    sys.stdin.readline()
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    print(json.dumps({"threads": n, "median_s": statistics.median(times)}), flush=True)


def scenario(label: str, modes: list[str], args) -> dict:
    procs = []
    for mode in modes:
        cmd = [sys.executable, __file__, WORKER, args.preset, str(args.steps), mode]
        # PyTorch's and arfm's own choices, whatever the parent's environment says.
        env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
        proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env
        )
        json.loads(proc.stdout.readline())  # its threads chosen before the next one starts
        procs.append(proc)
    for p in procs:
        json.loads(p.stdout.readline())  # built and warmed up
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    results = [json.loads(p.stdout.readline()) for p in procs]
    for p in procs:
        p.wait()
    total = sum(1 / r["median_s"] for r in results)
    steps = ", ".join(f"{r['median_s'] * 1e3:.0f} ms ({r['threads']} thr)" for r in results)
    print(f"{label:<42} {steps:<34} total {total:6.1f} steps/s")
    return {"label": label, "processes": results, "steps_per_s": total}


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == WORKER:
        worker(sys.argv[2], int(sys.argv[3]), sys.argv[4])
        return
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="demo")
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--json", default=None, help="also write the figures here")
    args = parser.parse_args()
    from arfm.threads import available_cores

    print(f"{available_cores()} cores, preset {args.preset}, {args.steps} timed steps per process")
    rows = [
        scenario("1. alone, default threads", ["default"], args),
        scenario("2. two side by side, default threads", ["default", "default"], args),
        scenario("3. two side by side, arfm's choice", ["auto", "auto"], args),
        scenario("4. two side by side, 1 thread each", ["1", "1"], args),
    ]
    if args.json:
        from arfm.io import atomic_write_json

        atomic_write_json(args.json, {"preset": args.preset, "steps": args.steps, "rows": rows})


if __name__ == "__main__":
    main()
