"""On a CUDA machine: 2 tiny training iterations with ``device=cuda``, checking placement.

Usage::

    python benchmarks/device_check.py                 # device=cuda, tiny preset, 2 iterations
    python benchmarks/device_check.py --device cuda:1 --method plain

Runs ``examples/train.py``'s ``main`` and asserts, while it runs, that the actor's and
the critic's parameters and buffers are on the device, every loss term of every
gradient step is on it, the collected batch is stored on it (``storing_device``) and
the env, physics included, stays on the CPU; then that the checkpoint loads on the CPU
and the final evaluation ran. Exits 0 and prints ``device check passed`` on success;
exits 2 (a clear message, no traceback) on a machine without CUDA. ``--device cpu`` runs
the same checks on the CPU (the script's own smoke test).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import train  # noqa: E402
import utils_train  # noqa: E402

from equievo.collectors import ENV_DEVICE  # noqa: E402
from equievo.utils.checkpoint import load_checkpoint  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cuda")
    p.add_argument("--method", default="equievo")
    args = p.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print(f"device_check: CUDA is not available here, nothing to check for --device {args.device}")
        raise SystemExit(2)
    seen = {"losses": 0, "batches": 0, "envs": 0}
    make_networks, make_collector, ppo_update = train.make_networks, train.make_collector, utils_train.ppo_update

    def on_device(tensors, what):
        wrong = {t.device for t in tensors if t.device.type != device.type}
        assert not wrong, f"{what}: expected on {device}, found tensors on {wrong}"

    def networks(cfg, env=None, *a, **k):
        actor, critic = make_networks(cfg, env, *a, **k)
        for name, net in (("actor", actor), ("critic", critic)):
            on_device(net.parameters(), f"{name} parameters")
            on_device(net.buffers(), f"{name} buffers")
        return actor, critic

    def collector(cfg, env, actor, iterations):
        assert env.device in (None, ENV_DEVICE), f"env: expected on the CPU, got {env.device}"
        assert env.base_env.device in (None, ENV_DEVICE), f"base env: expected on the CPU, got {env.base_env.device}"
        seen["envs"] += 1
        inner = make_collector(cfg, env, actor, iterations)

        class Checked:
            def __iter__(self):
                for batch in inner:
                    on_device(batch.values(True, True), "collected batch")
                    seen["batches"] += 1
                    yield batch

            def __getattr__(self, name):
                return getattr(inner, name)

        return Checked()

    def update(loss_module, minibatch, optimizers, max_grad_norm, critic_thread=False):
        loss_td, applied = ppo_update(loss_module, minibatch, optimizers, max_grad_norm, critic_thread=critic_thread)
        on_device([v for k, v in loss_td.items() if k.startswith("loss_")], "loss terms")
        seen["losses"] += 1
        return loss_td, applied

    train.make_networks, train.make_collector, utils_train.ppo_update = networks, collector, update
    try:
        with tempfile.TemporaryDirectory() as out:
            result = train.main(
                [
                    "preset=tiny",
                    f"method={args.method}",
                    f"device={args.device}",
                    "collector.iterations=2",
                    f"logging.output_dir={out}",
                ]
            )
            ckpt = load_checkpoint(Path(result["run_dir"]) / "checkpoints" / "last.pt")
    finally:
        train.make_networks, train.make_collector, utils_train.ppo_update = make_networks, make_collector, ppo_update
    assert seen["batches"] == 2 and seen["losses"] > 0 and seen["envs"] == 1, seen
    assert all(t.device.type == "cpu" for t in ckpt["actor"].values()), "checkpoint: expected to load on the CPU"
    assert result["eval"]["episodes"] >= 1
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else "the CPU"
    print(
        f"device check passed on {where}: {seen['batches']} batches, "
        f"{seen['losses']} gradient steps on {device}; env on the CPU; eval return "
        f"{result['eval']['return_mean']:.2f}"
    )
    return seen


if __name__ == "__main__":
    main()
