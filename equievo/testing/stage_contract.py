"""``StageContractEnv``: a physics-free task env that keeps the design-stage contract of docs/design.md §3.

Design stages are TorchRL transforms over a task env (``StructureStage``,
``AttributeStage``). To test a stage of your own without MuJoCo stepping, put it on
this env: it implements the contract to the letter and nothing else. An element whose
input ``STAGE`` is not CONTROL runs no control step (reward 0) and observes its
(edited) morphology; when both of its counters are 0 its control episode starts in
that same step, on a model compiled from the input morphology (the node count of each
compiled body is appended to ``env.compiled``); the next stage is derived from the
counters (``equievo.episode.stage_from_counters``); a control step pays 1 and the
episode ends after ``episode_len`` control steps.

Example:
    Check a stage against TorchRL's spec checker and watch one episode's stages
    (5 structure steps, 1 attribute step, then control)::

        >>> import torch
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from torchrl.envs.utils import check_env_specs
        >>> from equievo import keys
        >>> from equievo.envs import AttributeStage, StructureStage
        >>> from equievo.testing import StageContractEnv
        >>> env = TransformedEnv(StageContractEnv(batch_size=2), Compose(StructureStage(5), AttributeStage(1)))
        >>> check_env_specs(env, seed=0)
        >>> rollout = env.rollout(9, break_when_any_done=False)
        >>> rollout[keys.STAGE][0].tolist()
        [0, 0, 0, 0, 0, 1, 2, 2, 2]
        >>> len(env.base_env.compiled)  # one body per element compiled on entering control
        2
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from equievo import keys
from equievo.envs.morphology.presets import preset
from equievo.envs.morphology.tree import Morphology, stack_morphologies
from equievo.envs.scene.builder import compile_scene
from equievo.episode import Stage, stage_from_counters


class StageContractEnv(EnvBase):
    """A task env without physics that implements the stage contract (see the module docstring).

    Observation: ``keys.MORPHOLOGY`` (the padded tree), ``keys.NODE_SCALARS``
    ``[B, N, 2]`` (bone length and radius of each node), ``keys.STAGE``, both step
    counters and ``keys.CONTROL_STEPS`` ``[B, 1]``. Action: ``keys.ACTION``
    ``[B, N, 3]`` in ``[-1, 1]`` (ignored). Reward 1 per control step, 0 per design step.

    Args:
        batch_size: ``B``.
        morphology: a preset name or a ``Morphology``: every element's body at reset.
        max_nodes: padded node count ``N``.
        episode_len: control steps per episode.

    Attributes:
        compiled: node count of every body compiled at a control start, in order.
    """

    batch_locked = True

    def __init__(
        self,
        batch_size: int = 4,
        morphology: str | Morphology = "atomic",
        max_nodes: int = 12,
        episode_len: int = 3,
    ):
        if not isinstance(episode_len, int) or episode_len < 1:
            raise ValueError(f"argument 'episode_len': expected an int >= 1, got {episode_len!r}")
        super().__init__(batch_size=torch.Size([batch_size]))
        body = preset(morphology) if isinstance(morphology, str) else morphology
        self.max_nodes = max_nodes
        self.initial = stack_morphologies([body] * batch_size, max_nodes=max_nodes)
        self.episode_len = episode_len
        self.compiled: list[int] = []
        b, n = (batch_size,), max_nodes
        morph = Composite({k: Unbounded(shape=v.shape, dtype=v.dtype) for k, v in self.initial.items()}, shape=b)
        counter = Unbounded(shape=b, dtype=torch.int64)
        self.observation_spec = Composite(
            {
                keys.MORPHOLOGY: morph,
                keys.NODE_SCALARS: Unbounded(shape=(batch_size, n, 2)),
                keys.STAGE: Bounded(low=0, high=2, shape=b, dtype=torch.int64),
                keys.STRUCTURE_STEPS_LEFT: counter.clone(),
                keys.ATTRIBUTE_STEPS_LEFT: counter.clone(),
                keys.CONTROL_STEPS: Unbounded(shape=(batch_size, 1), dtype=torch.int64),
            },
            shape=b,
        )
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(batch_size, n, 3))
        self.reward_spec = Unbounded(shape=(batch_size, 1))

    def _observe(self, morphology, structure, attribute, steps) -> TensorDict:
        bone = morphology[keys.leaf(keys.BONE)].norm(dim=-1)
        return TensorDict(
            {
                keys.MORPHOLOGY: morphology,
                keys.NODE_SCALARS: torch.stack([bone, morphology[keys.leaf(keys.RADIUS)]], -1),
                keys.STRUCTURE_STEPS_LEFT: structure,
                keys.ATTRIBUTE_STEPS_LEFT: attribute,
                keys.STAGE: stage_from_counters(structure, attribute),
                keys.CONTROL_STEPS: steps,
            },
            batch_size=self.batch_size,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDict:
        zeros = torch.zeros(self.batch_size, dtype=torch.int64)
        return self._observe(self.initial.clone(), zeros, zeros.clone(), zeros[:, None].clone())

    def _step(self, tensordict: TensorDictBase) -> TensorDict:
        stage = tensordict[keys.STAGE]
        structure, attribute = tensordict[keys.STRUCTURE_STEPS_LEFT], tensordict[keys.ATTRIBUTE_STEPS_LEFT]
        morphology = tensordict[keys.MORPHOLOGY]
        design = stage != int(Stage.CONTROL)
        start = design & (structure == 0) & (attribute == 0)
        for i in start.nonzero().flatten().tolist():
            body = Morphology.from_tensordict(morphology[i])
            compile_scene([body], max_nodes=self.max_nodes)
            self.compiled.append(body.num_nodes)
        steps = tensordict[keys.CONTROL_STEPS]
        control = ~design[:, None]
        steps = torch.where(control, steps + 1, torch.zeros_like(steps))
        out = self._observe(morphology.clone(), structure.clone(), attribute.clone(), steps)
        out.set(keys.REWARD, control.float())
        done = control & (steps >= self.episode_len)
        out.set(keys.DONE, done)
        out.set(keys.TERMINATED, done.clone())
        return out

    def _set_seed(self, seed: int | None) -> None:
        torch.manual_seed(seed)


__all__ = ["StageContractEnv"]
