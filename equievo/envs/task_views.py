"""Pictures and MJCF of a task env's bodies: the rendering and export glue of ``MorphologyTaskEnv``.

``SceneViews`` is a mixin of ``MorphologyTaskEnv`` (``equievo.envs.base``): it reads
the env's physics, renderer, model cache and current morphology and adds the user
methods ``render``, ``render_morphology``, ``morphology`` and ``morphology_to_mjcf``.
"""

from __future__ import annotations

import mujoco
import numpy as np
from tensordict import TensorDictBase

from equievo.envs.builder import to_mjcf
from equievo.envs.model_cache import content_key
from equievo.envs.morphology import Morphology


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

    def render(
        self,
        index: int = 0,
        width: int = 320,
        height: int = 240,
        camera: int | str | mujoco.MjvCamera | None = None,
    ) -> np.ndarray:
        """Renders element ``index`` offscreen (``MUJOCO_GL=egl``) to ``uint8 [height, width, 3]``.

        Args:
            index: batch element.
            width: image width (at most ``scene_options.offscreen_size[0]``).
            height: image height.
            camera: camera id or name, an ``MjvCamera``, or ``None`` for the agent's
                tracking camera.
        """
        if not 0 <= index < self.batch_size[0]:
            raise ValueError(f"render argument 'index': expected 0 <= index < {self.batch_size[0]}, got {index}")
        model, data = self._physics.models[index], self._physics.datas[index]
        if camera is None:
            camera = self._physics.indices[index].camera_id
        return self._renderer.render(model, data, width=width, height=height, camera=camera)


__all__ = ["SceneViews"]
