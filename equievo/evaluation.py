"""Deterministic evaluation of a co-evolution policy, and what a person looks at afterwards.

``evaluate_policy`` runs one episode per batch element with the policy's mean action
(``ExplorationType.DETERMINISTIC``: Gaussian means, structure argmax) and reports the
mean and standard deviation of return and goals reached. ``record_episode`` renders one
episode offscreen, design stages included, to a list of RGB frames that ``save_video``
writes as MP4 or GIF.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from equievo import keys
from equievo.episode import Stage

logger = logging.getLogger(__name__)


def _base_env(env: EnvBase) -> EnvBase:
    return getattr(env, "base_env", env)


def _step_limit(td: TensorDictBase, env: EnvBase, max_steps: int | None) -> int:
    """``max_steps``, or the design steps left in the reset ``td`` plus a whole control episode."""
    if max_steps is not None:
        return max_steps
    design = td[keys.STRUCTURE_STEPS_LEFT].max() + td[keys.ATTRIBUTE_STEPS_LEFT].max()
    return int(design) + _base_env(env).max_steps + 1


def _std(values: list[float]) -> float:
    return float(np.std(values)) if len(values) > 1 else 0.0


@torch.no_grad()
def evaluate_policy(
    env: EnvBase,
    policy: TensorDictModuleBase,
    *,
    deterministic: bool = True,
    max_steps: int | None = None,
) -> dict:
    """Runs the first episode of every batch element to its end.

    Args:
        env: a (transformed) equievo task env; its batch size is the episode count.
        policy: the actor (any module writing the action keys).
        deterministic: use mean actions (``ExplorationType.DETERMINISTIC``).
        max_steps: step limit; defaults to the design steps plus the env's
            ``max_steps`` control steps, which every episode ends within.

    Returns:
        A JSON-ready dict: ``return_mean``, ``return_std``, ``goals_mean``,
        ``goals_std``, ``length_mean`` (control steps), ``episodes`` and per-episode
        lists ``returns``, ``goals``, ``lengths``, ``end_reasons`` and ``nodes``
        (node count of the body that was controlled).
    """
    batch = env.batch_size[0]
    returns = torch.zeros(batch, dtype=torch.float64)
    finished = torch.zeros(batch, dtype=torch.bool)
    goals = torch.zeros(batch, dtype=torch.int64)
    lengths = torch.zeros(batch, dtype=torch.int64)
    reasons = torch.zeros(batch, dtype=torch.int64)
    nodes = torch.zeros(batch, dtype=torch.int64)
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    td = env.reset()
    limit = _step_limit(td, env, max_steps)
    env_device = td.device if td.device is not None else torch.device("cpu")  # physics: the CPU
    params = next(iter(policy.parameters()), None) if isinstance(policy, torch.nn.Module) else None
    device = params.device if params is not None else env_device  # the policy may run on a GPU
    with set_exploration_type(mode):
        for _ in range(limit):
            td = env.step(policy(td.to(device)).to(env_device))
            nxt = td[keys.NEXT]
            live = ~finished
            returns[live] += nxt[keys.REWARD].squeeze(-1)[live].double()
            done = nxt[keys.DONE].squeeze(-1) & live
            goals[done] = nxt[keys.GOALS_REACHED].squeeze(-1)[done]
            lengths[done] = nxt[keys.CONTROL_STEPS].squeeze(-1)[done]
            reasons[done] = nxt[keys.END_REASON].squeeze(-1)[done]
            nodes[done] = nxt[keys.NODE_MASK].sum(-1)[done]
            finished |= done
            if finished.all():
                break
            td = step_mdp(td)
    if not finished.all():
        logger.warning("evaluate_policy: %d episodes did not end within %d steps", int((~finished).sum()), limit)
    r = returns[finished].tolist()
    g = goals[finished].double().tolist()
    return {
        "episodes": len(r),
        "return_mean": float(np.mean(r)) if r else math.nan,
        "return_std": _std(r),
        "goals_mean": float(np.mean(g)) if g else math.nan,
        "goals_std": _std(g),
        "length_mean": float(lengths[finished].double().mean()) if r else math.nan,
        "returns": r,
        "goals": goals[finished].tolist(),
        "lengths": lengths[finished].tolist(),
        "end_reasons": reasons[finished].tolist(),
        "nodes": nodes[finished].tolist(),
    }


@torch.no_grad()
def record_episode(
    env: EnvBase,
    policy: TensorDictModuleBase,
    *,
    index: int = 0,
    width: int = 320,
    height: int = 240,
    every: int = 2,
    max_steps: int | None = None,
    on_design_step: Callable[[TensorDictBase, int], None] | None = None,
) -> tuple[list[np.ndarray], TensorDictBase]:
    """Renders element ``index``'s first episode with mean actions.

    Design steps are shown as one frame each of the body being designed (its rest pose,
    lifted above the floor); control steps every ``every``-th step.

    Args:
        env: a (transformed) equievo task env.
        policy: the actor.
        index: which batch element to film.
        width: frame width in pixels.
        height: frame height in pixels.
        every: render every ``every``-th control step.
        max_steps: step limit (default: design steps + the env's ``max_steps``).
        on_design_step: optional callback ``(td, step)`` after each design step, e.g.
            to save a picture of the growing body.

    Returns:
        ``(frames, last_td)``: the RGB frames (``uint8 [H, W, 3]``) and the final
        TensorDict of the episode (its morphology is the evolved body).
    """
    base = _base_env(env)
    frames: list[np.ndarray] = []
    td = env.reset()
    limit = _step_limit(td, env, max_steps)
    control_steps = 0
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for step in range(limit):
            stage = int(td[keys.STAGE][index])
            if stage != int(Stage.CONTROL):
                frames.append(base.render_morphology(td[keys.MORPHOLOGY][index], width=width, height=height))
            elif control_steps % every == 0:
                frames.append(base.render(index, width=width, height=height))
            td = env.step(policy(td))
            if stage != int(Stage.CONTROL) and on_design_step is not None:
                on_design_step(td[keys.NEXT], step)
            control_steps += stage == int(Stage.CONTROL)
            if bool(td[keys.NEXT, keys.DONE][index]):
                td = td[keys.NEXT]
                break
            td = step_mdp(td)
    return frames, td


def save_video(frames: list[np.ndarray], path: str | Path, fps: int = 30) -> Path:
    """Writes frames as MP4 (``.mp4``, needs imageio-ffmpeg) or GIF (any other suffix).

    Falls back to GIF when no MP4 writer is available, and says so in the log.

    Args:
        frames: RGB frames, ``uint8 [H, W, 3]``.
        path: output file.
        fps: frames per second.

    Returns:
        The path written (its suffix may have become ``.gif``).

    Raises:
        ValueError: if ``frames`` is empty.
    """
    import imageio.v2 as imageio

    if not frames:
        raise ValueError("save_video: expected at least one frame, got none")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".mp4":
        try:
            imageio.mimsave(path, frames, fps=fps)
            return path
        except (ImportError, ValueError, RuntimeError) as err:  # no ffmpeg backend
            logger.warning("save_video: MP4 unavailable (%s); writing a GIF instead", err)
            path = path.with_suffix(".gif")
    imageio.mimsave(path, frames, duration=1000.0 / fps, loop=0)
    return path
