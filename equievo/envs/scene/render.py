"""Offscreen rendering of batch elements with ``mujoco.Renderer``.

Headless rendering needs ``MUJOCO_GL=egl`` (or ``osmesa``) set before ``mujoco`` is first
imported; ``import equievo`` sets that default (see its docstring). Renderers are
cached per (model, width, height) and closed by ``close``.
"""

from __future__ import annotations

import mujoco
import numpy as np

_CACHE_SIZE = 8


class SceneRenderer:
    """A small cache of ``mujoco.Renderer`` objects, one per (model, width, height).

    Args:
        cache_size: most renderers kept open; the oldest is closed beyond that.
    """

    def __init__(self, cache_size: int = _CACHE_SIZE):
        if cache_size < 1:
            raise ValueError(f"SceneRenderer argument 'cache_size': expected >= 1, got {cache_size}")
        self._cache_size = cache_size
        self._renderers: dict[tuple[int, int, int], tuple[mujoco.MjModel, mujoco.Renderer]] = {}

    def _get(self, model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
        key = (id(model), width, height)
        entry = self._renderers.get(key)
        if entry is not None and entry[0] is model:
            return entry[1]
        max_w, max_h = model.vis.global_.offwidth, model.vis.global_.offheight
        if width > max_w or height > max_h:
            raise ValueError(
                f"render size: expected width <= {max_w} and height <= {max_h} (the model's offscreen buffer, "
                f"SceneOptions.offscreen_size), got {width}x{height}"
            )
        if len(self._renderers) >= self._cache_size:
            oldest = next(iter(self._renderers))
            self._renderers.pop(oldest)[1].close()
        renderer = mujoco.Renderer(model, height=height, width=width)
        self._renderers[key] = (model, renderer)  # keeps the model alive while cached
        return renderer

    def render(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        width: int = 320,
        height: int = 240,
        camera: int | str | mujoco.MjvCamera = -1,
    ) -> np.ndarray:
        """Renders one frame.

        Args:
            model: the element's model.
            data: its data (positions are refreshed with ``mj_kinematics``; the state is
                not changed).
            width: image width in pixels.
            height: image height in pixels.
            camera: camera id, name, or an ``MjvCamera`` (-1: the free camera).

        Returns:
            ``uint8 [height, width, 3]`` RGB image.
        """
        if width < 1 or height < 1:
            raise ValueError(f"render size: expected positive width and height, got {width}x{height}")
        renderer = self._get(model, int(width), int(height))
        mujoco.mj_kinematics(model, data)
        renderer.update_scene(data, camera=camera)
        return renderer.render().copy()

    def close(self) -> None:
        """Closes every cached renderer."""
        while self._renderers:
            self._renderers.popitem()[1][1].close()


__all__ = ["SceneRenderer"]
