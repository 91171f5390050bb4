"""arfm.envs: the embedded Meta-World v3 benchmark (docs/benchmark.md).

Importing this package sets ``MUJOCO_GL=egl`` when it is unset, before MuJoCo loads, so that
cameras render headless. The light registry is re-exported here; the simulator-backed parts live
in their modules (they import MuJoCo):

- :mod:`arfm.envs.suites`       ``SUITES``, instructions, per-task step limits (no simulator)
- :mod:`arfm.envs.seeds`        initial-state seeds, collection and evaluation kept disjoint
- :mod:`arfm.envs.observation`  the observation keys, shapes and dtypes
- :mod:`arfm.envs.env`          ``MetaWorldEnv``: one seeded, goal-observable task with cameras
- :mod:`arfm.envs.render`       ``FastRenderer``: shadows, MSAA and reflections off
- :mod:`arfm.envs.noise`        the action-noise wrapper of the evaluation protocol (docs/benchmark.md)
- :mod:`arfm.envs.profiles`     corruption profiles of the demonstrations (no simulator)
- :mod:`arfm.envs.experts`      scripted experts, and an expert under a corruption profile
- :mod:`arfm.envs.collect`      demonstrations as a LeRobotDataset v3.0 (``arfm collect``)
- :mod:`arfm.envs.cli`          the ``arfm collect`` command line
"""

from arfm.envs.gl import default_gl_backend

default_gl_backend()

from arfm.envs.suites import INSTRUCTIONS, SUITES, Suite, get_suite  # noqa: E402

__all__ = ["INSTRUCTIONS", "SUITES", "Suite", "get_suite"]
