"""Dump seeded rollouts, specs, error messages and tiny training checkpoints of the three tasks.

Run from a checkout's root: ``python tests/golden/dump.py OUT``; compare two dumps with
``python tests/golden/compare.py A B``. It builds envs through the config (the same path as
the training scripts), so a restructuring that keeps behaviour gives identical dumps.
The few lines under "where the builders live" are the only ones that know a layout.
"""

from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path

import torch

ROOT = Path.cwd()
sys.path[:0] = [str(ROOT), str(ROOT / "examples")]

import equievo  # noqa: E402

assert Path(equievo.__file__).resolve().is_relative_to(ROOT.resolve()), equievo.__file__

# where the builders live (before and after the restructuring)
import inspect  # noqa: E402

from equievo.collectors import make_task_env  # noqa: E402
from equievo.configs import make_config  # noqa: E402
from equievo.envs import Morphology, preset  # noqa: E402

if "evolve" in inspect.signature(make_task_env).parameters:

    def build(cfg, num_envs, seed, evolve):
        return make_task_env(cfg, num_envs, seed, evolve=evolve)
else:

    def build(cfg, num_envs, seed, evolve):
        if cfg.task.name == "ants_sumo":
            import train_sumo

            return train_sumo.make_env(cfg, num_envs, seed, evolve)
        return make_task_env(cfg, num_envs, seed)


TASKS = ("ant_navigation", "humanoid_navigation", "ants_sumo")
TINY = ["preset=tiny", "collector.num_threads=1"]


def specs(env) -> dict[str, str]:
    return {
        name: repr(getattr(env, name))
        for name in (
            "full_observation_spec",
            "full_action_spec",
            "full_reward_spec",
            "full_done_spec",
            "full_state_spec",
        )
    }


def rollouts(out: Path) -> dict:
    report = {}
    for task in TASKS:
        for method in ("equievo", "plain"):
            cfg = make_config(TINY + [f"task={task}", f"method={method}"])
            env = build(cfg, 2, 7, cfg.method.evolve)
            torch.manual_seed(3)
            td = env.rollout(24, break_when_any_done=False)
            torch.save(td.to_dict(), out / f"rollout_{task}_{method}.pt")
            report[f"{task}/{method}"] = specs(env)
            env.close()
    return report


def message(fn) -> str:
    try:
        fn()
    except Exception as error:  # noqa: BLE001
        return f"{type(error).__name__}: {error}"
    return "no error"


def errors() -> dict[str, str]:
    cfg = make_config(TINY)
    env = build(cfg, 2, 0, True)
    env.reset()

    cases = {
        "unknown task": lambda: make_config(["task=walker"]),
        "bad field": lambda: make_config(["task.goal_radius=0"]),
        "bad method": lambda: make_config(["method=nope"]),
        "unknown preset": lambda: preset("spider"),
        "oversize": lambda: preset("humanoid").validate(max_nodes=8),
        "bad from_tensordict": lambda: Morphology.from_tensordict(preset("ant").to_tensordict(4).expand(2)),
        "missing action": lambda: env.step(env.reset()),
        "sumo structure": lambda: make_config(["task=ants_sumo", "task.structure_steps=2"]),
        "contact": lambda: make_config(["task.contact_cost_weight=1.0"]),
    }
    return {name: message(fn) for name, fn in cases.items()}


def checkpoints(out: Path) -> dict:
    import train
    import train_sumo

    from equievo.utils.checkpoint import load_checkpoint

    report = {}
    for name, script in (("train", train.main), ("train_sumo", train_sumo.main)):
        run = out / f"runs_{name}"
        script(TINY + [f"logging.output_dir={run}", "collector.iterations=2"])
        (ckpt,) = sorted(run.glob("*/checkpoints/last.pt"))
        data = load_checkpoint(ckpt)
        torch.save(data, out / f"checkpoint_{name}.pt")
        report[name] = {"config": data.get("config"), "keys": sorted(data)}
    return report


def main(out: str) -> None:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"specs": rollouts(out), "errors": errors()}
    try:
        report["checkpoints"] = checkpoints(out)
    except Exception:  # noqa: BLE001
        report["checkpoints"] = traceback.format_exc()
    (out / "report.json").write_text(json.dumps(report, indent=1, sort_keys=True, default=str))


if __name__ == "__main__":
    main(sys.argv[1])
