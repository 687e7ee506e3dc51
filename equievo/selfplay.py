"""Two-player training for Ants Sumo: an opponent pool and the split-batch self-play policy.

The rule that combines "both sides learn from the same rollouts" with "opponents from
the past" (used by ``examples/train_sumo.py``):

* The env batch of ``B`` scenes (``B`` even) is split in two halves. In scenes
  ``[0, B/2)`` agent slot 0 is side 0's *learner* and slot 1 a *past side-1 opponent*;
  in scenes ``[B/2, B)`` slot 0 is a *past side-0 opponent* and slot 1 side 1's
  *learner*. One collector batch therefore holds ``B/2`` learner trajectories of each
  side, each played against a frozen past version of the other side.
* Each side's PPO update uses exactly the transitions of its own learner slot
  (:func:`side_batch`): every transition a learning agent produced is used once, and
  nothing a learner produced is thrown away (the paper's code collects one batch per
  learner and drops the other agent's half). The opponents' transitions come from
  frozen snapshots, are off-policy for the learner, and are not learned from.
* Why not learner against learner in every scene: then the opponent is never a past
  checkpoint, which is the point of delta-uniform sampling (Bansal et al. 2018: it
  keeps a learner from over-fitting to, and cycling with, the current opponent).
* Opponents (:class:`OpponentPool`): after every iteration a snapshot (``state_dict``)
  of each side's actor joins that side's pool (the initial weights are snapshot 0);
  every episode (``SelfPlayPolicy(pool=...)``, ``selfplay.opponent_draw=episode``, the
  paper's code) or every iteration (``opponent_draw=iteration``) each side's opponent is
  drawn uniformly from the newest ``1 - delta`` of the other side's snapshots
  (``delta = 0.5``: the newer half). The
  pool lives in memory and is stored in the checkpoint (:meth:`OpponentPool.state_dict`),
  with its generator, so a resumed run draws the same opponents.
* A side whose method does not evolve (``plain``/``equi``) in an arena whose other side
  does: the attribute stage still runs for both agents; the non-evolving module's
  attribute action is replaced by zeros (in CompetEvo's scaling form: the template
  unchanged) and that side's design-step transitions are dropped from its update
  (:func:`control_only`), so it learns from its control steps alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from equievo import keys
from equievo.envs.tasks.sumo.outcome import Outcome
from equievo.episode import Stage

NUM_SIDES = 2


def _clone_state(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {name: value.detach().clone() for name, value in state.items()}


class OpponentPool:
    """Past actor snapshots of both sides and delta-uniform sampling among them.

    Args:
        delta: the oldest ``delta`` share of a side's snapshots is never drawn.
        seed: seed of the pool's own ``torch.Generator`` (kept apart from torch's global
            generator, so sampling an opponent changes no other random stream).

    Raises:
        ValueError: ``delta`` outside ``[0, 1)``.
    """

    def __init__(self, delta: float = 0.5, seed: int = 0) -> None:
        if not 0.0 <= delta < 1.0:
            raise ValueError(f"OpponentPool argument 'delta': expected in [0, 1), got {delta!r}")
        self.delta = float(delta)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.snapshots: list[list[dict[str, torch.Tensor]]] = [[] for _ in range(NUM_SIDES)]
        self.iterations: list[list[int]] = [[] for _ in range(NUM_SIDES)]

    def add(self, side: int, state: Mapping[str, torch.Tensor], iteration: int) -> None:
        """Stores a copy of ``state`` (an actor's ``state_dict``) as side ``side``'s newest snapshot."""
        self.snapshots[side].append(_clone_state(state))
        self.iterations[side].append(int(iteration))

    def candidates(self, side: int) -> range:
        """Indices the next draw of side ``side`` can return: ``[floor(delta * (n - 1)), n - 1]``.

        With snapshots ``0..v`` (``n = v + 1``) this is Bansal et al.'s ``U[delta * v, v]``.

        Raises:
            ValueError: the side has no snapshot yet.
        """
        n = len(self.snapshots[side])
        if n == 0:
            raise ValueError(f"OpponentPool.sample: side {side} has no snapshot; add() its initial actor first")
        return range(math.floor(self.delta * (n - 1)), n)

    def sample_index(self, side: int) -> int:
        """Draws the index of one of side ``side``'s snapshots, delta-uniformly (``sample``'s draw)."""
        choices = self.candidates(side)
        return choices[int(torch.randint(len(choices), (1,), generator=self.generator))]

    def sample(self, side: int) -> tuple[int, dict[str, torch.Tensor]]:
        """Draws one of side ``side``'s snapshots, delta-uniformly.

        Returns:
            ``(iteration of the snapshot, its state_dict)`` (the stored tensors; load,
            do not modify).
        """
        choices = self.candidates(side)
        pick = choices[int(torch.randint(len(choices), (1,), generator=self.generator))]
        return self.iterations[side][pick], self.snapshots[side][pick]

    def state_dict(self) -> dict:
        """Snapshots, their iterations, ``delta`` and the generator state (weights_only-safe)."""
        return {
            "delta": self.delta,
            "snapshots": [list(side) for side in self.snapshots],
            "iterations": [list(side) for side in self.iterations],
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: Mapping) -> None:
        """Restores what :meth:`state_dict` wrote."""
        self.delta = float(state["delta"])
        self.snapshots = [[_clone_state(s) for s in side] for side in state["snapshots"]]
        self.iterations = [[int(i) for i in side] for side in state["iterations"]]
        self.generator.set_state(state["generator"])


def _module_names(module: nn.Module, state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``state`` (a ``state_dict``, possibly in an actor's flattened layout ``frame.*``) keyed by the
    module's own parameter and buffer names (``module.0.frame.*``), as ``functional_call`` wants."""
    names = {n for n, _ in module.named_parameters()} | {n for n, _ in module.named_buffers()}
    out = {}
    for key, value in state.items():
        name = key if key in names else f"module.0.{key}"
        if name not in names:
            raise KeyError(
                f"opponent snapshot: entry {key!r} matches no parameter or buffer of {type(module).__name__}"
            )
        out[name] = value
    return out


class SelfPlayPolicy(TensorDictModuleBase):
    """The collector's policy over the ``"agents"`` group: learners and opponents by halves.

    Scenes ``[0, B/2)``: slot 0 ``learners[0]``, slot 1 ``opponents[1]``; scenes
    ``[B/2, B)``: slot 0 ``opponents[0]``, slot 1 ``learners[1]`` (module docstring).

    Args:
        learners: the two sides' actors being trained.
        opponents: actors of the same architectures holding past snapshots (side ``k``'s
            opponent module plays *as* side ``k``).
        evolves: per side, whether its method evolves; a side that does not gets a zero
            attribute action.
        pool: ``None``: each opponent module plays with the weights it holds (the caller
            loads one snapshot per iteration); an :class:`OpponentPool`: every episode
            draws its own opponent snapshot from the pool (the paper's code: a checkpoint
            per episode), on its first step (design stage, or control step 0 without
            one); the opponent module then runs with each scene's snapshot
            (``torch.func.functional_call``, once per distinct snapshot in the step).
    """

    def __init__(
        self,
        learners: Sequence[nn.Module],
        opponents: Sequence[nn.Module],
        evolves: Sequence[bool],
        pool: OpponentPool | None = None,
    ) -> None:
        super().__init__()
        self.learners = nn.ModuleList(learners)
        self.opponents = nn.ModuleList(opponents)
        self.evolves = tuple(bool(e) for e in evolves)
        self.pool = pool
        #: Per side, the pool index of each of its opponent scenes' snapshot (``-1``: not drawn yet).
        self.assigned: list[torch.Tensor] = [torch.empty(0, dtype=torch.int64) for _ in range(NUM_SIDES)]
        self._in_design: list[torch.Tensor] = [torch.empty(0, dtype=torch.bool) for _ in range(NUM_SIDES)]
        prefix = keys.AGENTS if isinstance(keys.AGENTS, tuple) else (keys.AGENTS,)
        self.in_keys = [(*prefix, *(k if isinstance(k, tuple) else (k,))) for k in learners[0].in_keys]
        self.out_keys = [(*prefix, *(k if isinstance(k, tuple) else (k,))) for k in learners[0].out_keys]

    def _run(self, module: nn.Module, group: TensorDictBase, side: int) -> TensorDictBase:
        out = module(group.clone())
        if not self.evolves[side] and keys.ATTRIBUTE_ACTION in out.keys(True, True):
            out.set(keys.ATTRIBUTE_ACTION, torch.zeros_like(out.get(keys.ATTRIBUTE_ACTION)))
        return out

    def _run_opponent(self, group: TensorDictBase, side: int) -> TensorDictBase:
        """Side ``side``'s opponent on its scenes: the module's own weights, or each scene's snapshot."""
        if self.pool is None:
            return self._run(self.opponents[side], group, side)
        self._draw(group, side)
        assigned = self.assigned[side]
        parts, order = [], []
        for index in assigned.unique().tolist():
            rows = (assigned == index).nonzero().squeeze(-1)
            module = self.opponents[side]
            state = _module_names(module, self.pool.snapshots[side][index])
            # non-persistent buffers (constants, not in a state_dict) keep the module's own values
            out = torch.func.functional_call(module, state, (group[rows].clone(),), strict=False)
            if not self.evolves[side] and keys.ATTRIBUTE_ACTION in out.keys(True, True):
                out.set(keys.ATTRIBUTE_ACTION, torch.zeros_like(out.get(keys.ATTRIBUTE_ACTION)))
            parts.append(out)
            order.append(rows)
        out = torch.cat(parts)
        return out[torch.argsort(torch.cat(order))]

    def _draw(self, group: TensorDictBase, side: int) -> None:
        """Draws a snapshot for every scene of ``group`` whose episode starts at this step.

        An episode starts at its first design step, or at control step 0 when the scene's
        previous step was not a design step (no design stage, or a fresh reset).
        """
        n = group.batch_size[0]
        if self.assigned[side].numel() != n:
            self.assigned[side] = torch.full((n,), -1, dtype=torch.int64)
            self._in_design[side] = torch.zeros(n, dtype=torch.bool)
        stage = group.get(keys.STAGE, None)
        steps = group.get(keys.CONTROL_STEPS, None)
        stage = torch.full((n,), int(Stage.CONTROL)) if stage is None else stage.reshape(n).cpu()
        design = stage != int(Stage.CONTROL)
        start = (design & ~self._in_design[side]) | (self.assigned[side] < 0)
        if steps is not None:
            start |= ~design & (steps.reshape(n).cpu() == 0) & ~self._in_design[side]
        self._in_design[side] = design
        for row in start.nonzero().squeeze(-1).tolist():
            self.assigned[side][row] = self.pool.sample_index(side)

    def opponent_iterations(self, side: int) -> float:
        """Mean iteration of side ``side``'s snapshots now assigned to scenes (``nan`` before any draw)."""
        if self.pool is None or self.assigned[side].numel() == 0 or bool((self.assigned[side] < 0).any()):
            return float("nan")
        its = [self.pool.iterations[side][i] for i in self.assigned[side].tolist()]
        return sum(its) / len(its)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """Writes every agent's outputs into ``td[keys.AGENTS]``."""
        group = td.get(keys.AGENTS)
        b = group.batch_size[0]
        if b % 2 or group.batch_size[-1] != NUM_SIDES:
            raise ValueError(
                f"SelfPlayPolicy: expected {keys.AGENTS!r} of batch [B, 2] with B even, got {list(group.batch_size)}"
            )
        h = b // 2
        before = set(group.keys(True, True))
        grid = [
            [self._run(self.learners[0], group[:h, 0], 0), self._run_opponent(group[h:, 0], 0)],
            [self._run_opponent(group[:h, 1], 1), self._run(self.learners[1], group[h:, 1], 1)],
        ]
        outs = [out for slot in grid for out in slot]
        written = set.intersection(*(set(out.keys(True, True)) - before for out in outs))
        written |= {k for k in self.learners[0].out_keys if all(k in out.keys(True, True) for out in outs)}
        for key in sorted(written, key=str):
            slots = [torch.cat([top.get(key), bottom.get(key)]) for top, bottom in grid]
            group.set(key, torch.stack(slots, dim=1))
        return td


def learner_rows(batch_size: int, side: int) -> slice:
    """The scenes in which side ``side``'s learner plays (``[0, B/2)`` or ``[B/2, B)``)."""
    h = batch_size // 2
    return slice(0, h) if side == 0 else slice(h, batch_size)


def side_batch(batch: TensorDictBase, side: int) -> TensorDictBase:
    """Side ``side``'s learner transitions as a single-agent batch ``[B/2, T]``.

    The agent slot ``side`` of ``batch[keys.AGENTS]`` and of ``batch["next", keys.AGENTS]``
    in the learner's scenes: the single-agent keys (observation, design, ``action``,
    ``sample_log_prob``, and under ``"next"`` ``reward``, ``done``, ``terminated``), so
    GAE, ``CoEvolutionPPOLoss`` and the normalisers run on it unchanged.
    """
    rows = learner_rows(batch.batch_size[0], side)
    out = batch.get(keys.AGENTS)[rows, :, side]
    out.set(keys.NEXT, batch.get(keys.NEXT).get(keys.AGENTS)[rows, :, side])
    return out


def control_only(flat: TensorDictBase) -> TensorDictBase:
    """The transitions of a flat single-agent batch taken in the control stage."""
    return flat[flat.get(keys.STAGE) == int(Stage.CONTROL)]


def side_metrics(side_td: TensorDictBase) -> dict[str, float]:
    """A learner's episodes in its batch: mean return and win / lose / draw rates.

    Args:
        side_td: :func:`side_batch`'s output (``[B/2, T]``; every batch starts fresh episodes).
    """
    nxt = side_td.get(keys.NEXT)
    done = nxt.get(keys.DONE).squeeze(-1)
    outcome = nxt.get(keys.OUTCOME[1:]).squeeze(-1)[done]
    episodes = int(done.sum())
    result = {"episodes": float(episodes)}
    if episodes == 0:
        return result
    finished = done.flip(-1).cumsum(-1).flip(-1) > 0  # steps of episodes that ended in the batch
    result["return"] = float(nxt.get(keys.REWARD).squeeze(-1)[finished].sum()) / episodes
    for name, value in (("win_rate", Outcome.WIN), ("lose_rate", Outcome.LOSS), ("draw_rate", Outcome.DRAW)):
        result[name] = float((outcome == int(value)).float().mean())
    return result


__all__ = ["NUM_SIDES", "OpponentPool", "SelfPlayPolicy", "control_only", "learner_rows", "side_batch", "side_metrics"]
