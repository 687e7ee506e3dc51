"""Deterministic evaluation of a co-evolution policy, and what a person looks at afterwards.

``evaluate_policy`` runs one episode per batch element with the policy's mean action
(``ExplorationType.DETERMINISTIC``: Gaussian means, structure argmax) and reports the
mean and standard deviation of return and goals reached. ``record_episode`` renders one
episode offscreen, design stages included (each step held ``hold_frames`` frames), control
through the tracking camera beside a camera that keeps body and goal in view, to a list of
RGB frames that ``save_video`` writes as MP4 or GIF.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from pathlib import Path

import imageio.v2 as imageio
import mujoco
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from equievo import keys
from equievo.envs.morphology.tree import Morphology
from equievo.episode import Stage

logger = logging.getLogger(__name__)


def _base_env(env: EnvBase) -> EnvBase:
    return getattr(env, "base_env", env)


def _step_limit(td: TensorDictBase, env: EnvBase, max_steps: int | None) -> int:
    """``max_steps``, or the design steps left in the reset ``td`` plus a whole control episode."""
    if max_steps is not None:
        return max_steps
    design = td[keys.STRUCTURE_STEPS_LEFT].max() + td[keys.ATTRIBUTE_STEPS_LEFT].max()
    return int(design) + _base_env(env).max_control_steps + 1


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
        lists ``returns``, ``goals``, ``lengths``, ``end_reasons``, ``nodes`` (node
        count of the body that was controlled) and ``bodies`` (that body,
        ``Morphology.to_dict``; pictures of the evolved bodies are drawn from it). Envs
        without ``keys.MORPHOLOGY`` (several agents) leave ``bodies`` out.
    """
    batch = env.batch_size[0]
    returns = torch.zeros(batch, dtype=torch.float64)
    finished = torch.zeros(batch, dtype=torch.bool)
    goals = torch.zeros(batch, dtype=torch.int64)
    lengths = torch.zeros(batch, dtype=torch.int64)
    reasons = torch.zeros(batch, dtype=torch.int64)
    nodes = torch.zeros(batch, dtype=torch.int64)
    bodies: list[dict | None] = [None] * batch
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
            if keys.MORPHOLOGY in nxt.keys():
                for i in done.nonzero().flatten().tolist():
                    bodies[i] = Morphology.from_tensordict(nxt[keys.MORPHOLOGY][i].cpu()).to_dict()
            finished |= done
            if finished.all():
                break
            td = step_mdp(td)
    if not finished.all():
        logger.warning("evaluate_policy: %d episodes did not end within %d steps", int((~finished).sum()), limit)
    r = returns[finished].tolist()
    g = goals[finished].double().tolist()
    result = {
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
    if any(body is not None for body in bodies):
        result["bodies"] = [body for body, done in zip(bodies, finished.tolist(), strict=True) if done]
    return result


#: Frames each design step is shown for in :func:`record_episode` (0.5 s at 30 fps).
DESIGN_HOLD_FRAMES = 15
#: The views :func:`record_episode` films control with.
VIEWS = ("both", "goal", "track")


def goal_camera(root: np.ndarray, goal: np.ndarray, fovy: float = 45.0, margin: float = 1.0) -> mujoco.MjvCamera:
    """A free camera looking down at 50 degrees on the midpoint of ``root`` and ``goal``,
    pulled back until both, and ``margin`` metres around each, are in its view.

    Args:
        root: the body's world position ``[3]``.
        goal: the goal's world position ``[3]``.
        fovy: the camera's vertical field of view in degrees (MuJoCo's default 45).
        margin: metres kept in view around each point (the body's extent).
    """
    root, goal = np.asarray(root, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = [(root[0] + goal[0]) / 2, (root[1] + goal[1]) / 2, 0.3]
    radius = float(np.linalg.norm(root[:2] - goal[:2])) / 2 + margin
    camera.distance = max(3.0, 1.2 * radius / math.tan(math.radians(fovy) / 2))
    camera.elevation = -50.0
    camera.azimuth = 90.0
    return camera


def _pad_to(frame: np.ndarray, width: int) -> np.ndarray:
    """``frame`` centred on a ``width``-wide grey canvas (the design frames of ``view="both"``)."""
    canvas = np.full((frame.shape[0], width, 3), 64, dtype=np.uint8)
    left = (width - frame.shape[1]) // 2
    canvas[:, left : left + frame.shape[1]] = frame
    return canvas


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
    hold_frames: int = DESIGN_HOLD_FRAMES,
    view: str = "both",
) -> tuple[list[np.ndarray], TensorDictBase]:
    """Renders element ``index``'s first episode with mean actions.

    Each design step is shown for ``hold_frames`` frames of the body being designed (its
    rest pose, lifted above the floor); control steps every ``every``-th step, through
    ``view``: ``"goal"`` a camera that keeps the body and the goal marker in view
    (:func:`goal_camera`), ``"track"`` the agent's tracking camera, ``"both"`` the two side
    by side (frames ``2 * width`` wide; the design frames centred on them). Tasks without
    a goal (``keys.TARGET``) film control with the tracking camera in every view.

    Args:
        env: a (transformed) equievo task env.
        policy: the actor.
        index: which batch element to film.
        width: frame width in pixels (of each view).
        height: frame height in pixels.
        every: render every ``every``-th control step.
        max_steps: step limit (default: design steps + the env's ``max_control_steps``).
        on_design_step: optional callback ``(td, step)`` after each design step, e.g.
            to save a picture of the growing body.
        hold_frames: frames per design step (default :data:`DESIGN_HOLD_FRAMES`, 0.5 s
            at 30 fps).
        view: one of :data:`VIEWS`.

    Raises:
        ValueError: naming ``hold_frames`` or ``view`` when out of range.

    Returns:
        ``(frames, last_td)``: the RGB frames (``uint8 [H, W, 3]``) and the final
        TensorDict of the episode (its morphology is the evolved body).
    """
    if isinstance(hold_frames, bool) or not isinstance(hold_frames, int) or hold_frames < 1:
        raise ValueError(f"record_episode argument 'hold_frames': expected an int >= 1, got {hold_frames!r}")
    if view not in VIEWS:
        raise ValueError(f"record_episode argument 'view': expected one of {list(VIEWS)}, got {view!r}")
    base = _base_env(env)
    frames: list[np.ndarray] = []
    td = env.reset()
    limit = _step_limit(td, env, max_steps)
    control_steps = 0
    full_width = 2 * width if view == "both" else width

    def control_frame(td: TensorDictBase) -> np.ndarray:
        track = base.render(index, width=width, height=height) if view != "goal" else None
        if view == "track" or keys.TARGET not in td.keys(True, True):
            track = track if track is not None else base.render(index, width=width, height=height)
            return _pad_to(track, full_width)
        target = td[keys.TARGET][index].double().cpu().numpy()
        root = target - td[keys.GOAL][index].double().cpu().numpy()  # GOAL: target minus root
        overview = base.render(index, width=width, height=height, camera=goal_camera(root, target))
        return overview if track is None else np.concatenate([track, overview], axis=1)

    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for step in range(limit):
            stage = int(td[keys.STAGE][index])
            if stage != int(Stage.CONTROL):
                picture = base.render_morphology(td[keys.MORPHOLOGY][index], width=width, height=height)
                frames.extend([_pad_to(picture, full_width)] * hold_frames)
            elif control_steps % every == 0:
                frames.append(control_frame(td))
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
