"""What the pictures of Ants Sumo look at: a scene's model and data, and the arena camera.

``SumoViews`` is a mixin of ``AntsSumo`` (``equievo.envs.tasks.sumo.env``); ``render`` itself is
``equievo.envs.tasks.scene_env.BatchedSceneEnv``'s, with ``arena_camera()`` as the default view.
"""

from __future__ import annotations

import mujoco

from equievo.envs.scene.builder import SceneIndex


class SumoViews:
    """Scene access and the arena camera of an ``AntsSumo`` (mixin; see the module docstring)."""

    def scene(self, index: int) -> tuple[mujoco.MjModel, mujoco.MjData, SceneIndex]:
        """Scene ``index``'s model, data and index (read them; edit only through ``set_state``)."""
        return self._models[index], self._physics.datas[index], self._scenes[index]

    def arena_camera(self, distance: float | None = None, elevation: float = -40.0) -> mujoco.MjvCamera:
        """A free camera looking at the arena's centre from ``distance`` (default: 2.2 x the largest radius)."""
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.lookat[:] = (0.0, 0.0, self.arena_height)
        camera.distance = 2.2 * self.arena_radius[1] if distance is None else float(distance)
        camera.elevation, camera.azimuth = float(elevation), 90.0
        return camera

    def _default_camera(self, index: int) -> mujoco.MjvCamera:
        """The arena camera (every scene has the same arena centre)."""
        return self.arena_camera()


__all__ = ["SumoViews"]
