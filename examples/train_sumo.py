"""Train two sides of Ants Sumo, each with its own actor, critic and PPO, against past opponents.

Run it as::

    python examples/train_sumo.py                                    # EquiEvo vs EquiEvo, "quick" preset
    python examples/train_sumo.py method=equievo opponent_method=plain   # two methods in one arena (§4.2)
    python examples/train.py task=ants_sumo ...                      # the same (train.py hands over)
    python examples/train_sumo.py resume=outputs/<run>/checkpoints/last.pt
    python examples/train_sumo.py resume=auto chunk=5    # skip / continue / start, 5 iterations at most
    python examples/train_sumo.py --multirun opponent_method=plain,equi,evo   # one run per opponent

The config is Hydra's primary config ``train_sumo`` (``equievo/configs/``; ``task=ants_sumo``
is its default; the ``opponent_method=`` group sets ``selfplay.opponent_method``; the sumo
reward weights and ``task.dense_anneal_iterations`` are task fields, ``selfplay.delta`` the
opponent window). Side 0 trains ``method``, side 1 ``opponent_method`` (default: the same).

The rule that lets both sides learn from the same rollouts while each plays past
opponents is in ``equievo/selfplay.py``'s docstring: the first half of the scenes pits
side 0's learner (agent slot 0) against a past side-1 snapshot, the second half a past
side-0 snapshot against side 1's learner (slot 1); each side updates on all of, and only,
its learner's transitions; opponents are drawn delta-uniformly every episode (``selfplay.opponent_draw``).

The loop per iteration: set the dense-to-sparse weight, collect one batch with a
TorchRL ``Collector`` (the ``SumoAttributeStage`` in front when a side evolves), then
per side GAE and PPO epochs exactly as ``examples/train.py`` (``make_objective``,
``optimise``), the side's actor snapshot into the pool, log, checkpoint (atomic), draw
the next opponents. At the end: a deterministic match series side 0 vs side 1
(``eval.json``). Outputs go to ``<logging.output_dir>/<run name>/``. ``chunk=`` and
``resume=auto`` work as in ``examples/train.py``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import os
import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig
from tqdm import tqdm
from utils_train import configure_torch, make_collector, make_env, make_objective, optimise

from equievo.configs import (
    Config,
    ConfigError,
    check_task_overrides,
    finished_run,
    read_hydra_run,
    read_run,
    register_configs,
)
from equievo.envs.tasks.sumo.outcome import competevo_dense_weight
from equievo.matches import play_matches
from equievo.policy_loading import make_side_networks
from equievo.run_dir import LOG_SIZES_KEY, log_sizes, open_run
from equievo.selfplay import NUM_SIDES, OpponentPool, SelfPlayPolicy, control_only, side_batch, side_metrics
from equievo.tournament import fixed_design
from equievo.utils.atomic import atomic_write_text
from equievo.utils.checkpoint import get_rng_states, save_checkpoint, set_rng_states
from equievo.utils.loggers import log_metrics, make_logger
from equievo.utils.metrics import time_metrics
from equievo.utils.threads import intra_op_threads

log = logging.getLogger("equievo.train_sumo")

TASK = "ants_sumo"


def dense_weight(cfg: Config, iteration: int) -> float | None:
    """The dense-term weight of ``iteration`` (from 1); ``None`` when annealing is off."""
    horizon = cfg.task.dense_anneal_iterations
    return competevo_dense_weight(iteration - 1, horizon) if horizon > 0 else None


def make_pool(cfg: Config) -> OpponentPool:
    """The opponent pool: ``selfplay.delta``, its generator seeded with ``seed``."""
    return OpponentPool(cfg.selfplay.delta, seed=cfg.seed)


def collection(cfg: Config) -> Config:
    """The config the env and the collector are built from: with ``selfplay.side_samples=full``
    ``collector.num_envs`` and ``collector.frames_per_batch`` doubled, so that each side's half
    (``side_batch``) holds ``collector.frames_per_batch`` transitions of its own learner."""
    if cfg.selfplay.side_samples == "half":
        return cfg
    c = cfg.collector
    return dataclasses.replace(
        cfg, collector=dataclasses.replace(c, num_envs=2 * c.num_envs, frames_per_batch=2 * c.frames_per_batch)
    )


def check_task(cfg: Config) -> Config:
    """Refuses a config of another task than Ants Sumo (``task.name``) or of a Ray collector
    (``collector.kind``: the opponents and the dense weight are set on the local env)."""
    if cfg.task.name != TASK:
        raise ValueError(f"task.name: train_sumo trains {TASK!r}, got {cfg.task.name!r}")
    if cfg.collector.kind != "local":  # the dense weight and the opponents are set on this process's env
        raise ConfigError(f"collector.kind: Ants Sumo collects locally, expected 'local', got {cfg.collector.kind!r}.")
    if cfg.logging.eval_every:  # train.py's periodic evaluation; Sumo's evaluation is its final match series
        raise ConfigError(
            f"logging.eval_every: Ants Sumo evaluates by its final matches, expected 0, got {cfg.logging.eval_every}."
        )
    if cfg.logging.log_video:
        raise ConfigError(
            "logging.log_video: Ants Sumo films its matches with examples/tournament.py video=true, "
            "expected false, got true."
        )
    return cfg


def main(argv: list[str] | None = None, *, cfg: Config | None = None, checkpoint: dict | None = None) -> dict:
    """Trains both sides; returns the last metrics, the final matches and the run directory.

    Args:
        argv: ``key=value`` overrides (``task=ants_sumo`` implied, ``resume=<path>`` included).
        cfg: an already built config instead of ``argv`` (Hydra, or ``train.py task=ants_sumo``).
        checkpoint: the checkpoint ``cfg`` resumes, with ``cfg``.
    """
    # ---- config ------------------------------------------------------------------
    if cfg is None:
        cfg, checkpoint = read_run(argv or [], "train_sumo")
    check_task(cfg)
    run_dir = Path(cfg.logging.output_dir) / cfg.run_name
    if (done := finished_run(cfg)) is not None:  # resume=auto on a finished run
        return {"metrics": {}, "eval": done, "run_dir": str(run_dir), "skipped": True}
    with open_run(cfg, checkpoint):  # one run per directory, one writer, metadata.json
        return train_run(cfg, checkpoint, run_dir)


def train_run(cfg: Config, checkpoint: dict | None, run_dir: Path) -> dict:
    """:func:`main`'s training of both sides, inside the run directory it holds."""
    c = cfg.collector
    configure_torch(cfg)
    methods = cfg.selfplay.side_methods(cfg.method)
    evolve = any(m.evolve for m in methods)
    ckpt_dir = run_dir / "checkpoints"

    # ---- env, one actor / critic / loss / optimisers per side, opponents ----------
    env = make_env(cfg, collection(cfg).collector.num_envs, cfg.seed, evolve)
    actors, critics, losses, advantages, optimizers = [], [], [], [], []
    for method in methods:
        actor, critic = make_side_networks(cfg, method, env)
        loss_module, advantage, opts = make_objective(cfg, actor, critic)
        for items, item in zip(
            (actors, critics, losses, advantages, optimizers),
            (actor, critic, loss_module, advantage, opts),
            strict=True,
        ):
            items.append(item)
    opponents = [copy.deepcopy(actor) for actor in actors]
    for opponent in opponents:
        opponent.requires_grad_(False)
    pool = make_pool(cfg)
    start_iteration, frames = 0, 0
    if checkpoint:
        for k in range(NUM_SIDES):
            actors[k].load_state_dict(checkpoint["actors"][k])
            critics[k].load_state_dict(checkpoint["critics"][k])
            for opt, state in zip(optimizers[k], checkpoint["optimizers"][k], strict=True):
                opt.load_state_dict(state)
        pool.load_state_dict(checkpoint["pool"])
        start_iteration, frames = checkpoint["iteration"], checkpoint["frames"]
        log.info("resumed at iteration %d", start_iteration)
    else:
        for k in range(NUM_SIDES):
            pool.add(k, actors[k].state_dict(), 0)
    remaining = c.iterations - start_iteration
    if remaining < 0:  # 0: a finished checkpoint, only its final matches are (re)played
        raise ValueError(
            f"collector.iterations: the checkpoint is at iteration {start_iteration}, "
            f"expected at least that, got {c.iterations}."
        )
    iterations = min(remaining, cfg.chunk or remaining)  # this invocation's (chunk=N: at most N)
    per_episode = cfg.selfplay.opponent_draw == "episode"
    policy = SelfPlayPolicy(actors, opponents, [m.evolve for m in methods], pool=pool if per_episode else None)

    # ---- collector ------------------------------------------------------------------
    collector = make_collector(collection(cfg), env, policy, max(iterations, 1))
    if checkpoint:
        set_rng_states(checkpoint["rng"])
        env.base_env.generator.set_state(checkpoint["env_rng"])
    logger = make_logger(
        cfg.logging.backend,
        cfg.run_name,
        cfg.logging.output_dir,
        project=cfg.logging.wandb_project,
        offline=cfg.logging.wandb_offline,
        config=cfg.to_dict(),
        group=cfg.logging.wandb_group,
        tags=cfg.logging.wandb_tags,
        entity=cfg.logging.wandb_entity,
    )
    bar = tqdm(total=iterations, disable=not cfg.logging.progress_bar, desc=cfg.run_name, unit="it")
    drawn = [0, 0]

    def prepare(iteration: int) -> None:
        # opponents and the dense-to-sparse weight of the coming batch
        for k in range(NUM_SIDES):
            if not per_episode:  # per episode: SelfPlayPolicy draws from the pool as episodes start
                drawn[k], state_dict = pool.sample(k)
                opponents[k].load_state_dict(state_dict)
        env.base_env.set_dense_weight(dense_weight(cfg, iteration))
        collector.update_policy_weights_()

    def state(iteration: int) -> dict:
        return {
            "actors": [a.state_dict() for a in actors],
            "critics": [v.state_dict() for v in critics],
            "optimizers": [[opt.state_dict() for opt in opts] for opts in optimizers],
            "pool": pool.state_dict(),
            "methods": [m.name for m in methods],
            "rng": get_rng_states(),
            "env_rng": env.base_env.generator.get_state(),
            "iteration": iteration,
            "frames": frames,
            "config": cfg.to_dict(),
            LOG_SIZES_KEY: log_sizes(run_dir),
        }

    # ---- the loop --------------------------------------------------------------------
    metrics: dict[str, float] = {}
    prepare(start_iteration + 1)
    iteration = start_iteration
    t_collect, cpu_start = time.perf_counter(), time.process_time()
    for offset, batch in enumerate(collector if iterations else ()):
        iteration = start_iteration + offset + 1
        collect_s = time.perf_counter() - t_collect
        t_update = time.perf_counter()
        frames += batch.numel()
        metrics = {}
        if env.base_env.dense_weight is not None:  # None: annealing off, the plain sum of every term
            metrics["train/dense_weight"] = env.base_env.dense_weight
        with intra_op_threads(cfg.ppo.update_threads):  # GAE and the epochs on all cores
            for k in range(NUM_SIDES):
                side = side_batch(batch, k)
                with torch.no_grad():
                    advantages[k](side)
                metrics.update({f"train/side{k}_{name}": v for name, v in side_metrics(side).items()})
                metrics[f"train/side{k}_opponent_iteration"] = (
                    policy.opponent_iterations(1 - k) if per_episode else float(drawn[1 - k])
                )  # per episode: the mean over the scenes' last draws
                flat = side.reshape(-1)
                if evolve and not methods[k].evolve:
                    flat = control_only(flat)
                loss_sums, n_steps, skipped = optimise(cfg, losses[k], optimizers[k], flat)
                actors[k].update_normalizer(flat)
                critics[k].update_normalizer(flat)
                pool.add(k, actors[k].state_dict(), iteration)
                metrics.update({f"loss/side{k}_{name}": v / n_steps for name, v in loss_sums.items()})
                metrics[f"loss/side{k}_skipped_updates"] = float(skipped)
        update_s = time.perf_counter() - t_update
        metrics.update(time_metrics(batch.numel(), collect_s, update_s))
        metrics["time/cpu_s"] = time.process_time() - cpu_start  # all threads; immune to other processes
        metrics["time/frames"] = float(frames)
        log_metrics(logger, metrics, iteration)
        bar.update(1)
        bar.set_postfix(frames=frames, win0=f"{metrics.get('train/side0_win_rate', float('nan')):.2f}")
        if iteration % cfg.logging.checkpoint_every == 0 or iteration == c.iterations:
            save_checkpoint(ckpt_dir / f"iter_{iteration:04d}.pt", state(iteration))
        if iteration % cfg.logging.checkpoint_every == 0 or offset + 1 == iterations:
            save_checkpoint(ckpt_dir / "last.pt", state(iteration))
        if iteration < c.iterations:
            prepare(iteration + 1)
        t_collect, cpu_start = time.perf_counter(), time.process_time()
    bar.close()
    collector.shutdown()
    if iteration < c.iterations:  # chunk=N stopped it: the next invocation resumes last.pt
        log.info("stopped after iteration %d of %d (chunk=%d)", iteration, c.iterations, cfg.chunk)
        env.close()
        return {"metrics": metrics, "eval": None, "run_dir": str(run_dir), "iteration": iteration}

    # ---- final deterministic matches: side 0 (agent 0) against side 1 ----------------
    eval_env = make_env(cfg, 2 * max(1, (cfg.logging.eval_episodes + 1) // 2), cfg.seed + 10_000, evolve)
    result = play_matches(
        eval_env,
        fixed_design(actors[0], methods[0].evolve or not evolve),
        fixed_design(actors[1], methods[1].evolve or not evolve),
        cfg.logging.eval_episodes,
    )
    result.update(iteration=c.iterations, frames=frames, run=cfg.run_name, methods=[m.name for m in methods])
    log_metrics(logger, {f"eval/side0_{k}": result[k] for k in ("win_rate", "lose_rate", "draw_rate")}, c.iterations)
    atomic_write_text(run_dir / "eval.json", json.dumps(result, indent=2))  # last: the run is done
    eval_env.close()
    env.close()
    log.info(
        "side 0 (%s) vs side 1 (%s): win %.2f lose %.2f draw %.2f",
        methods[0].name,
        methods[1].name,
        result["win_rate"],
        result["lose_rate"],
        result["draw_rate"],
    )
    return {"metrics": metrics, "eval": result, "run_dir": str(run_dir)}


@hydra.main(version_base=None, config_name="train_sumo")
def cli(node: DictConfig) -> None:
    """The command line: Hydra composes the config (``--multirun`` sweeps call this per run)."""
    cfg, checkpoint = read_hydra_run(node, "train_sumo")
    out = main(cfg=cfg, checkpoint=checkpoint)
    print(json.dumps({k: v for k, v in (out["eval"] or {}).items() if not isinstance(v, list)}, indent=2))


if __name__ == "__main__":
    # a launcher's jobs (submitit) unpickle this script's functions, which refer to the sibling
    # modules (utils_train, train_sumo): put examples/ on their import path
    paths = [str(Path(__file__).resolve().parent), os.environ.get("PYTHONPATH")]
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, paths))
    register_configs()
    try:  # a task field the chosen task lacks: name the task and its fields (Hydra names the class only)
        check_task_overrides(sys.argv[1:], "train_sumo")
    except ConfigError as error:
        sys.exit(str(error))
    cli()
