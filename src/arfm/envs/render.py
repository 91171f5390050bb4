"""Fast offscreen rendering of Meta-World cameras on the CPU (docs/benchmark.md).

MuJoCo's default visual quality (shadow maps, 4x MSAA, floor reflections) renders a 64 px frame
at about 10 frames/s on one CPU core with Mesa; with shadows, MSAA and reflections off and the
offscreen buffer sized to the image it is 8-15x faster and still shows everything a policy needs.
"""

from __future__ import annotations

import mujoco
import numpy as np

from arfm.envs.gl import rendering_error

#: Cameras whose images come out upside down (rotated by 180°) in Meta-World's scene.
ROTATED_CAMERAS: frozenset[str] = frozenset({"corner", "corner2"})


class FastRenderer:
    """Renders named cameras of one MuJoCo model as uint8 images [S, S, 3].

    Changes the model's visual settings in place (shadows and MSAA off, offscreen buffer of at
    S x S pixels), so create one renderer per model. Cameras in ``ROTATED_CAMERAS`` are
    turned by 180° so that images come out upright.
    """

    def __init__(self, model: mujoco.MjModel, size: int) -> None:
        if size < 1:
            raise ValueError(f"image size must be >= 1, got {size}")
        self.size = size
        model.vis.quality.shadowsize = 0
        model.vis.quality.offsamples = 0
        model.vis.global_.offwidth = size
        model.vis.global_.offheight = size
        try:
            self._renderer = mujoco.Renderer(model, height=size, width=size)
        except Exception as err:  # any failure to load or use an OpenGL platform
            raise rendering_error(err) from err
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._camera_ids = {
            model.camera(i).name: i for i in range(model.ncam) if model.camera(i).name
        }

    def render(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """The image [S, S, 3] uint8 of ``camera`` in the current state ``data``."""
        if camera not in self._camera_ids:
            raise ValueError(f"unknown camera {camera!r}; the model has {sorted(self._camera_ids)}")
        self._renderer.update_scene(data, camera=self._camera_ids[camera])
        image = self._renderer.render()
        if camera in ROTATED_CAMERAS:
            image = image[::-1, ::-1]
        return np.ascontiguousarray(image)

    def close(self) -> None:
        self._renderer.close()
