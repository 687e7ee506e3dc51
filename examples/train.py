"""Train a co-evolving agent with stage-aware PPO (EquiEvo and its baselines).

Run it as::

    python examples/train.py                                  # Ant Navigation, EquiEvo, "quick" preset
    python examples/train.py method=plain seed=1              # the "Ant" baseline
    python examples/train.py preset=paper method=evo method.frame=goal   # Evo+DN, paper budget
    python examples/train.py resume=outputs/<run>/checkpoints/last.pt    # continue a run
    python examples/train.py resume=auto chunk=5   # skip if finished, else continue; 5 iterations at most
    python examples/train.py --multirun seed=0,1,2 method=plain,equievo  # a sweep, one run after another

The config is Hydra's (``equievo/configs/``, the one config schema): ``task=``,
``method=``, ``preset=`` (and ``opponent_method=``) pick group options, other keys are
dotted field paths in Hydra's override syntax (``network.value_mlp=[128,64]``,
``ppo.clip_value=null``); ``--cfg job`` prints the resolved config, ``--help`` the groups.
The script reads top to bottom: config, env (task + design stages), networks, loss and
optimisers, collector, then the loop (collect, GAE, PPO epochs, log, checkpoint) and a
final deterministic evaluation. Outputs go to ``<logging.output_dir>/<run name>/``:
``scalars/*.csv`` (CSV logger), ``checkpoints/{iter_XXXX,last}.pt`` and ``eval.json``;
Hydra itself writes nothing and keeps the working directory. ``chunk=N`` stops after N
iterations of this invocation (``last.pt`` written, no evaluation yet) without changing the
result; ``resume=auto`` skips a finished run and continues a partial one
(``examples/experiments.py`` runs the paper's experiments this way, docs/experiments.md).
"""

from __future__ import annotations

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
from train_sumo import main as train_sumo_main
from utils_train import (
    configure_torch,
    evaluate_during_training,
    log_episode_video,
    make_collector,
    make_env,
    make_objective,
    optimise,
)

from equievo.configs import (
    TWO_PLAYER_TASKS,
    Config,
    ConfigError,
    check_task_overrides,
    finished_run,
    read_hydra_run,
    read_run,
    register_configs,
)
from equievo.evaluation import evaluate_policy
from equievo.policy_loading import make_networks
from equievo.run_dir import LOG_SIZES_KEY, log_sizes, open_run
from equievo.utils.atomic import atomic_write_text
from equievo.utils.checkpoint import get_rng_states, save_checkpoint, set_rng_states
from equievo.utils.loggers import log_metrics, make_logger
from equievo.utils.metrics import EpisodeStatistics, time_metrics
from equievo.utils.threads import intra_op_threads

log = logging.getLogger("equievo.train")


def main(argv: list[str] | None = None, *, cfg: Config | None = None, checkpoint: dict | None = None) -> dict:
    """Trains one run; returns its last metrics, its evaluation and its directory.

    Args:
        argv: ``key=value`` overrides (as on the command line, ``resume=<path>`` included).
        cfg: an already built config instead of ``argv`` (the Hydra entry point).
        checkpoint: the checkpoint ``cfg`` resumes, with ``cfg``.
    """
    # ---- config ------------------------------------------------------------------
    if cfg is None:
        cfg, checkpoint = read_run(argv or [], "train")
    if cfg.task.name in TWO_PLAYER_TASKS:  # two sides, own loop
        return train_sumo_main(cfg=cfg, checkpoint=checkpoint)
    run_dir = Path(cfg.logging.output_dir) / cfg.run_name
    if (done := finished_run(cfg)) is not None:  # resume=auto on a finished run
        return {"metrics": {}, "eval": done, "run_dir": str(run_dir), "skipped": True}
    with open_run(cfg, checkpoint):  # one run per directory, one writer, metadata.json
        return train_run(cfg, checkpoint, run_dir)


def train_run(cfg: Config, checkpoint: dict | None, run_dir: Path) -> dict:
    """:func:`main`'s training, inside the run directory it holds."""
    c = cfg.collector
    configure_torch(cfg)
    ckpt_dir = run_dir / "checkpoints"

    # ---- env, networks, loss, optimisers --------------------------------------------
    env = make_env(cfg, c.num_envs, cfg.seed)
    actor, critic = make_networks(cfg, env)
    loss_module, advantage, optimizers = make_objective(cfg, actor, critic)
    start_iteration, frames = 0, 0
    if checkpoint:
        actor.load_state_dict(checkpoint["actor"])
        critic.load_state_dict(checkpoint["critic"])
        for opt, state in zip(optimizers, checkpoint["optimizers"], strict=True):
            opt.load_state_dict(state)
        start_iteration, frames = checkpoint["iteration"], checkpoint["frames"]
        log.info("resumed %s at iteration %d", cfg.resume, start_iteration)
    remaining = c.iterations - start_iteration
    if remaining < 0:  # 0: a finished checkpoint, only its final evaluation is (re)done
        raise ValueError(
            f"collector.iterations: the checkpoint is at iteration {start_iteration}, "
            f"expected at least that, got {c.iterations}."
        )
    iterations = min(remaining, cfg.chunk or remaining)  # this invocation's (chunk=N: at most N)

    # ---- collector ------------------------------------------------------------------
    collector = make_collector(cfg, env, actor, max(iterations, 1))
    if checkpoint:
        # After the collector's construction, which resets the env and may call the policy:
        # the next batch then draws exactly what the uninterrupted run drew.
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

    def state(iteration: int) -> dict:
        return {
            "actor": actor.state_dict(),
            "critic": critic.state_dict(),
            "optimizers": [opt.state_dict() for opt in optimizers],
            "rng": get_rng_states(),
            "env_rng": env.base_env.generator.get_state(),
            "iteration": iteration,
            "frames": frames,
            "config": cfg.to_dict(),
            LOG_SIZES_KEY: log_sizes(run_dir),
        }

    # ---- the loop --------------------------------------------------------------------
    metrics: dict[str, float] = {}
    iteration = start_iteration
    t_collect, cpu_start = time.perf_counter(), time.process_time()
    for offset, batch in enumerate(collector if iterations else ()):
        iteration = start_iteration + offset + 1
        collect_s = time.perf_counter() - t_collect
        t_update = time.perf_counter()
        frames += batch.numel()
        with intra_op_threads(cfg.ppo.update_threads):
            with torch.no_grad():
                advantage(batch)
            metrics = EpisodeStatistics(c.num_envs).update(batch)  # every batch starts fresh episodes
            flat = batch.reshape(-1)
            loss_sums, n_steps, skipped = optimise(cfg, loss_module, optimizers, flat)
        actor.update_normalizer(flat)
        critic.update_normalizer(flat)
        collector.update_policy_weights_()
        update_s = time.perf_counter() - t_update

        metrics.update({f"loss/{k}": v / n_steps for k, v in loss_sums.items()})
        metrics["loss/skipped_updates"] = float(skipped)
        metrics.update(time_metrics(batch.numel(), collect_s, update_s))
        # CPU seconds of the process (every thread): a machine shared with other runs
        # stretches the wall-clock time, not this.
        metrics["time/cpu_s"] = time.process_time() - cpu_start
        metrics["time/frames"] = float(frames)
        log_metrics(logger, metrics, iteration)
        bar.update(1)
        bar.set_postfix(
            frames=frames,
            ret=f"{metrics.get('train/episode_return', float('nan')):.1f}",
            fps=f"{metrics.get('time/fps', 0.0):.0f}",
        )
        if iteration % cfg.logging.checkpoint_every == 0 or iteration == c.iterations:
            save_checkpoint(ckpt_dir / f"iter_{iteration:04d}.pt", state(iteration))
        if iteration % cfg.logging.checkpoint_every == 0 or offset + 1 == iterations:
            save_checkpoint(ckpt_dir / "last.pt", state(iteration))
        if cfg.logging.eval_every and iteration % cfg.logging.eval_every == 0 and iteration < c.iterations:
            log_metrics(logger, evaluate_during_training(cfg, actor, iteration), iteration)  # RNG restored
        t_collect, cpu_start = time.perf_counter(), time.process_time()
    bar.close()
    collector.shutdown()
    if iteration < c.iterations:  # chunk=N stopped it: the next invocation resumes last.pt
        log.info("stopped after iteration %d of %d (chunk=%d)", iteration, c.iterations, cfg.chunk)
        env.close()
        return {"metrics": metrics, "eval": None, "run_dir": str(run_dir), "iteration": iteration}

    # ---- final deterministic evaluation ---------------------------------------------
    eval_env = make_env(cfg, cfg.logging.eval_episodes, cfg.seed + 10_000)
    result = evaluate_policy(eval_env, actor)
    result.update(iteration=c.iterations, frames=frames, run=cfg.run_name)
    log_metrics(logger, {f"eval/{k}": v for k, v in result.items() if isinstance(v, float)}, c.iterations)
    if cfg.logging.log_video:
        log_episode_video(cfg, logger, actor, c.iterations)
    atomic_write_text(run_dir / "eval.json", json.dumps(result, indent=2))  # last: the run is done
    eval_env.close()
    env.close()
    log.info("evaluation: %s", result)
    return {"metrics": metrics, "eval": result, "run_dir": str(run_dir)}


@hydra.main(version_base=None, config_name="train")
def cli(node: DictConfig) -> None:
    """The command line: Hydra composes the config (``--multirun`` sweeps call this per run)."""
    cfg, checkpoint = read_hydra_run(node, "train")
    out = main(cfg=cfg, checkpoint=checkpoint)
    print(json.dumps(out["eval"], indent=2))


if __name__ == "__main__":
    # a launcher's jobs (submitit) unpickle this script's functions, which refer to the sibling
    # modules (utils_train, train_sumo): put examples/ on their import path
    paths = [str(Path(__file__).resolve().parent), os.environ.get("PYTHONPATH")]
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, paths))
    register_configs()
    try:  # a task field the chosen task lacks: name the task and its fields (Hydra names the class only)
        check_task_overrides(sys.argv[1:], "train")
    except ConfigError as error:
        sys.exit(str(error))
    cli()
