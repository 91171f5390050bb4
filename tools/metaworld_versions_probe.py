"""Does another Meta-World or MuJoCo release change what arfm's benchmark records?

Scripted-expert rollouts of seven tasks (six of `goal` and button-press-topdown-wall-v3, whose
shaped reward differs between metaworld 3.0.0 and 3.1.1), two seeds each, 120 steps: the 39-dim
states, Meta-World's reward, the success flags and both 64-px cameras every 40 steps. Record
once with the project's environment and once with the other release unpacked first on the path
(nothing is installed), then compare::

    .venv/bin/python tools/metaworld_versions_probe.py record /tmp/mw311.npz
    pip download metaworld==3.0.0 --no-deps -d /tmp/mw300 && unzip -q -d /tmp/mw300/x /tmp/mw300/*.whl
    PYTHONPATH=/tmp/mw300/x .venv/bin/python tools/metaworld_versions_probe.py record /tmp/mw300.npz
    .venv/bin/python tools/metaworld_versions_probe.py compare /tmp/mw311.npz /tmp/mw300.npz

Measured (docs/lerobot.md, "Installing beside LeRobot"): metaworld 3.0.0 on MuJoCo 3.3.0 gives
bit-identical states, images and successes, and differs only in the reward of
button-press-topdown-wall-v3; MuJoCo 3.3.7 (the same way, `pip download mujoco==3.3.7`) changes
the states of every task (by up to 1e-2) and a success flag.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

STEPS, SEEDS = 120, (11, 12)


def record(path: str) -> None:
    import arfm.envs  # noqa: F401, I001  (its GL backend must be set before MuJoCo loads)
    import metaworld
    import mujoco
    from arfm.envs.env import MetaWorldEnv
    from arfm.envs.experts import expert, expert_action
    from arfm.envs.suites import get_suite

    tasks = [*list(get_suite("goal").tasks)[:6], "button-press-topdown-wall-v3"]
    out = {}
    for task in tasks:
        env, policy = MetaWorldEnv(task, image_size=64, max_steps=STEPS), expert(task)
        for seed in SEEDS:
            obs = env.reset(seed)
            states, rewards, success, images = [obs], [], [], []
            for t in range(STEPS):
                if t % 40 == 0:
                    o = env.observation()
                    images.append(np.stack([o[k] for k in sorted(o) if "images" in k]))
                step = env.step(expert_action(policy, obs))
                obs = step.obs
                states.append(obs)
                rewards.append(step.reward)
                success.append(step.success)
            key = f"{task}/{seed}"
            out |= {f"{key}/state": np.array(states), f"{key}/reward": np.array(rewards)}
            out |= {f"{key}/success": np.array(success), f"{key}/images": np.array(images)}
    np.savez(path, **out)
    print(f"metaworld {metaworld.__file__}, mujoco {mujoco.__version__}: wrote {path}")


def compare(a_path: str, b_path: str) -> int:
    a, b = np.load(a_path), np.load(b_path)
    differ = [k for k in a.files if not np.array_equal(a[k], b[k])]
    for k in differ:
        gap = np.abs(a[k].astype(float) - b[k].astype(float)).max()
        print(f"differs: {k} (max |a - b| {gap:.3g})")
    print(f"{len(a.files) - len(differ)} of {len(a.files)} arrays identical")
    return 1 if differ else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    sub.add_parser("record").add_argument("out")
    cmp = sub.add_parser("compare")
    cmp.add_argument("a")
    cmp.add_argument("b")
    args = parser.parse_args()
    if args.what == "record":
        record(args.out)
        return 0
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())
