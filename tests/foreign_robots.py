"""Small LeRobotDatasets v3.0 of robots that are neither Meta-World nor LIBERO, for tests.

Written with LeRobot's own writer (``LeRobotDataset.create`` / ``add_frame`` / ``save_episode``
/ ``finalize``), in the key layouts real recordings use:

- :func:`so100_like`: a single SO-100-style arm at 30 fps: cameras ``observation.images.front``
  and ``observation.images.wrist``, 6-dim ``observation.state`` and ``action`` named as LeRobot's
  so100 driver names them (``shoulder_pan.pos`` ... ``gripper.pos``, a list), the gripper in
  [0, 100] (open ~90, closed ~10), no success column;
- :func:`aloha_like`: a bimanual ALOHA-style pair at 50 fps: cameras
  ``observation.images.cam_high``, ``cam_left_wrist``, ``cam_right_wrist``, 14-dim state and
  action named as ALOHA's recordings name them (``{"motors": [left_waist, ..., left_gripper,
  right_waist, ..., right_gripper]}``), grippers in [0, 1], and a ``next.success`` column
  (every third episode fails: no frame true).

Every episode moves smoothly (sinusoidal joints plus a little noise), each gripper closes and
opens again (held for several frames), and the cameras see it: a textured scene with an object
that follows the arm, the wrist view panning with the wrist joint and darkened by a closed
gripper, plus pixel noise, so the image similarities have something to measure. Building one
takes a second or two. The builders return the dataset root.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

SO100_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll")
SO100_NAMES = [f"{j}.pos" for j in (*SO100_JOINTS, "gripper")]
SO100_TASKS = ("pick up the cube and put it in the box", "push the block to the left")
SO100_FPS = 30

ALOHA_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
ALOHA_NAMES = [f"{side}_{j}" for side in ("left", "right") for j in (*ALOHA_JOINTS, "gripper")]
ALOHA_TASKS = ("hand the cube over from the left arm to the right", "insert the peg")
ALOHA_FPS = 50


def _image_spec(size: int) -> dict:
    return {"dtype": "image", "shape": (size, size, 3), "names": ["height", "width", "channels"]}


def _vector_spec(names) -> dict:
    n = len(names["motors"]) if isinstance(names, dict) else len(names)
    return {"dtype": "float32", "shape": (n,), "names": names}


def gripper_command(length: int, open_: float, closed: float, rng: np.random.Generator):
    """float [T]: open, closed from about a third of the episode, open again from about two
    thirds, with 2-frame ramps and noise of 1 % of the range, clipped to the range."""
    t = np.arange(length)
    close_at = length // 3 + int(rng.integers(-2, 3))
    open_at = 2 * length // 3 + int(rng.integers(-2, 3))
    closing = np.clip((t - close_at + 1) / 2.0, 0.0, 1.0) - np.clip((t - open_at + 1) / 2.0, 0, 1)
    g = open_ + (closed - open_) * closing
    g = g + 0.01 * abs(open_ - closed) * rng.normal(size=length)
    return np.clip(g, min(open_, closed), max(open_, closed))


def joint_motion(length: int, dims: int, amplitude: float, rng: np.random.Generator):
    """float [T, dims]: each joint a slow sinusoid of its own phase, plus small noise."""
    t = np.arange(length)[:, None] / max(1, length - 1)
    phase = rng.uniform(0, 2 * np.pi, size=dims)
    freq = rng.uniform(0.5, 1.0, size=dims)
    q = amplitude * np.sin(2 * np.pi * freq * t + phase) * np.linspace(1.0, 0.5, dims)
    return q + 0.01 * amplitude * rng.normal(size=q.shape)


class Scene:
    """A fixed block texture, twice the image side, that the cameras look at."""

    def __init__(self, size: int, rng: np.random.Generator):
        self.size = size
        block = max(2, size // 8)
        n = 2 * size // block + 1
        tex = rng.integers(30, 220, size=(n, n, 3), dtype=np.uint8)
        self.texture = np.kron(tex, np.ones((block, block, 1), np.uint8))[: 2 * size, : 2 * size]
        self.rng = rng

    def view(self, pan: float, tilt: float, obj: tuple[float, float] | None, dark: float):
        """uint8 [size, size, 3]: the window at (pan, tilt) in [0, 1], a bright square at
        ``obj`` (fractions of the side), darkened by ``dark`` in [0, 1], plus pixel noise."""
        s = self.size
        x0, y0 = round(pan * (s - 1)), round(tilt * (s - 1))
        img = self.texture[y0 : y0 + s, x0 : x0 + s].astype(np.float64)
        if obj is not None:
            side = max(3, s // 5)
            x, y = (round(v * (s - side)) for v in obj)
            img[y : y + side, x : x + side] = (250, 230, 40)
        img *= 1.0 - 0.5 * dark
        img += self.rng.normal(0.0, 3.0, size=img.shape)
        return np.clip(img, 0, 255).astype(np.uint8)


def _unit(x: np.ndarray) -> np.ndarray:
    """x rescaled to [0, 1] (a constant to 0.5)."""
    lo, hi = float(x.min()), float(x.max())
    return np.full_like(x, 0.5) if hi - lo < 1e-9 else (x - lo) / (hi - lo)


def _write(root: Path, repo_id: str, fps: int, features: dict, episodes) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(repo_id, fps=fps, features=features, root=root, use_videos=False)
    for task, frames in episodes:
        for t in range(len(frames["action"])):
            ds.add_frame({"task": task, **{k: v[t] for k, v in frames.items()}})
        ds.save_episode()
    ds.finalize()
    return Path(root)


def so100_like(
    root: str | Path,
    n_episodes: int = 4,
    length: int = 30,
    image_size: int = 40,
    seed: int = 0,
    cameras: bool = True,
    state: bool = True,
) -> Path:
    """An SO-100-style dataset at ``root`` (created; must not exist): episode e has
    ``length + 2 * (e % 3)`` frames and the task ``SO100_TASKS[e % 2]``.

    ``cameras=False`` / ``state=False`` leave the cameras / ``observation.state`` out (a dataset
    whose reward could see no observation)."""
    rng = np.random.default_rng(seed)
    features = {}
    if cameras:
        features |= {
            "observation.images.front": _image_spec(image_size),
            "observation.images.wrist": _image_spec(image_size),
        }
    if state:
        features["observation.state"] = _vector_spec(SO100_NAMES)
    features["action"] = _vector_spec(SO100_NAMES)
    episodes = []
    for e in range(n_episodes):
        n = length + 2 * (e % 3)
        q = np.empty((n, 6))
        q[:, :5] = joint_motion(n, 5, 40.0, rng)  # degrees, as LeRobot's so100 driver reports
        q[:, 5] = gripper_command(n, 90.0, 10.0, rng)
        # The commanded target leads the measured position by a frame.
        action = np.concatenate([q[1:], q[-1:]]) + rng.normal(0.0, 0.2, size=q.shape)
        action[:, 5] = np.clip(action[:, 5], 0.0, 100.0)
        frames = {"action": action.astype(np.float32)}
        if state:
            frames["observation.state"] = q.astype(np.float32)
        if cameras:
            scene = Scene(image_size, rng)
            pan, tilt = _unit(q[:, 0]), _unit(q[:, 1])
            closed = 1.0 - _unit(q[:, 5])
            frames["observation.images.front"] = np.stack(
                [scene.view(0.5, 0.5, (pan[t], 0.3 + 0.4 * tilt[t]), 0.0) for t in range(n)]
            )
            frames["observation.images.wrist"] = np.stack(
                [scene.view(_unit(q[:, 3])[t], tilt[t], None, closed[t]) for t in range(n)]
            )
        episodes.append((SO100_TASKS[e % len(SO100_TASKS)], frames))
    return _write(Path(root), "arfm/so100_like", SO100_FPS, features, episodes)


def aloha_like(
    root: str | Path,
    n_episodes: int = 4,
    length: int = 30,
    image_size: int = 40,
    seed: int = 0,
) -> Path:
    """An ALOHA-style bimanual dataset at ``root`` (created; must not exist): episode e has
    ``length + 2 * (e % 3)`` frames, the task ``ALOHA_TASKS[e % 2]``, and fails when
    ``e % 3 == 2`` (``next.success`` true on its last 3 frames otherwise)."""
    rng = np.random.default_rng(seed)
    names = {"motors": ALOHA_NAMES}
    cams = ("cam_high", "cam_left_wrist", "cam_right_wrist")
    features = {f"observation.images.{c}": _image_spec(image_size) for c in cams}
    features |= {
        "observation.state": _vector_spec(names),
        "action": _vector_spec(names),
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }
    episodes = []
    for e in range(n_episodes):
        n = length + 2 * (e % 3)
        q = np.empty((n, 14))
        for arm in (0, 7):
            q[:, arm : arm + 6] = joint_motion(n, 6, 0.8, rng)  # radians
            q[:, arm + 6] = gripper_command(n, 1.0, 0.0, rng)
        action = np.concatenate([q[1:], q[-1:]]) + rng.normal(0.0, 0.005, size=q.shape)
        action[:, [6, 13]] = np.clip(action[:, [6, 13]], 0.0, 1.0)
        success = e % 3 != 2
        scene = Scene(image_size, rng)
        left, right = _unit(q[:, 0]), _unit(q[:, 7])
        frames = {
            "observation.images.cam_high": np.stack(
                [scene.view(0.5, 0.5, (left[t], 0.5 * right[t]), 0.0) for t in range(n)]
            ),
            "observation.images.cam_left_wrist": np.stack(
                [scene.view(_unit(q[:, 4])[t], left[t], None, 1 - q[t, 6]) for t in range(n)]
            ),
            "observation.images.cam_right_wrist": np.stack(
                [scene.view(_unit(q[:, 11])[t], right[t], None, 1 - q[t, 13]) for t in range(n)]
            ),
            "observation.state": q.astype(np.float32),
            "action": action.astype(np.float32),
            "next.success": ((np.arange(n) >= n - 3) & success)[:, None],
        }
        episodes.append((ALOHA_TASKS[e % len(ALOHA_TASKS)], frames))
    return _write(Path(root), "arfm/aloha_like", ALOHA_FPS, features, episodes)
