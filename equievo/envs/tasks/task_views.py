"""Pictures and MJCF of a task env's bodies: the rendering and export glue of ``MorphologyTaskEnv``.

``SceneViews`` is a mixin of ``MorphologyTaskEnv`` (``equievo.envs.tasks.task_env``): it reads
the env's renderer, model cache and current morphology and adds the user methods
``render_morphology``, ``morphology`` and ``morphology_to_mjcf`` (``render``, the picture
of a running scene, is ``equievo.envs.tasks.scene_env.BatchedSceneEnv``'s).
"""

from __future__ import annotations

import mujoco
import numpy as np
from tensordict import TensorDictBase

from equievo.envs.scene.builder import to_mjcf
from equievo.envs.scene.model_cache import content_key
from equievo.envs.morphology.tree import Morphology


class SceneViews:
    """Rendering and export of a ``MorphologyTaskEnv``'s bodies (mixin; see the module docstring)."""

    def render_morphology(
        self,
        morphology: Morphology | TensorDictBase,
        width: int = 320,
        height: int = 240,
        camera: int | str | mujoco.MjvCamera | None = None,
    ) -> np.ndarray:
        """Renders a morphology standing at rest in the task scene (design stages, pictures).

        Args:
            morphology: a ``Morphology`` or one row of ``keys.MORPHOLOGY`` (batch ``[]``).
            width: image width in pixels.
            height: image height in pixels.
            camera: camera id, name or ``MjvCamera``; ``None`` for the agent's tracking camera.

        Returns:
            ``uint8 [height, width, 3]`` RGB image.

        Raises:
            MorphologyError: if the morphology does not compile.
        """
        if isinstance(morphology, TensorDictBase):
            key, morphology = content_key(morphology), Morphology.from_tensordict(morphology)
        else:
            key = content_key(morphology.to_tensordict(self.max_nodes))
        model, index, _ = self._compile_cached(morphology, key)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)  # tracking cameras need the subtree centres of mass
        return self._renderer.render(
            model, data, width=width, height=height, camera=index.camera_id if camera is None else camera
        )

    def morphology(self, index: int) -> Morphology:
        """The current morphology of element ``index`` (as used by its model)."""
        return Morphology.from_tensordict(self._morph[index])

    def morphology_to_mjcf(self, index: int = 0) -> str:
        """MJCF XML of element ``index``'s current (possibly evolved) morphology in the task scene."""
        return to_mjcf([self.morphology(index)], self.scene_options, max_nodes=self.max_nodes)


__all__ = ["SceneViews"]
