"""Before/after of the equievo networks in one process: a base commit's LRF against this tree's.

Usage::

    python benchmarks/ab_networks.py --base fca552f          # B=64 x T=32 collected batch
    python benchmarks/ab_networks.py --base fca552f --quick  # smoke size

Exports the base commit's ``equievo`` package (``git archive``) into a temporary
folder under the name ``equievo_base`` (imports rewritten), collects one batch with
this tree's equievo policy, gives a copy of each LRF network the base commit's
``SubequivariantGNN`` with the same weights and times, interleaved in random order on the same inputs:
each LRF's forward + backward (actor's on its control samples, critic's on all), the
whole PPO step (loss forward + backward) and one policy call at ``B`` in inference
mode, with this tree's frames swapped for the base ones. Times are CPU time of the
process (``time.process_time``), medians, on 1 torch thread; it prints the largest
output difference of each pair (the two compute the same function) and the
ratios after / before.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import random
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from train_throughput import Pipeline  # noqa: E402


def export_base(commit: str, into: Path) -> None:
    """Writes ``commit``'s ``equievo`` package to ``into/equievo_base`` with its imports renamed."""
    data = subprocess.run(
        ["git", "-C", str(ROOT), "archive", commit, "equievo"], check=True, capture_output=True
    ).stdout
    with tarfile.open(fileobj=BytesIO(data)) as tar:
        tar.extractall(into, filter="data")
    (into / "equievo").rename(into / "equievo_base")
    for path in (into / "equievo_base").rglob("*.py"):
        text = re.sub(r"\bequievo(?=[. ])", "equievo_base", path.read_text())
        path.write_text(text)


def base_frame(frame, mp_module):
    """A copy of ``frame`` whose GNN is the base commit's ``SubequivariantGNN`` with the same weights.

    Only the GNN is swapped (this pass changed the GNN's modules, not the frame
    wrapper), so the comparison holds whatever the frame's own inputs are.
    """
    gnn = frame.gnn
    embed, layer = gnn.embed, gnn.layers[0]
    hidden = tuple(m.out_features for m in list(layer.phi.mlp)[:-1] if isinstance(m, torch.nn.Linear))
    base_gnn = mp_module.SubequivariantGNN(
        embed.in_vectors,
        embed.mlp[0].in_features - embed.num_gram,
        layer.vector_channels,
        layer.scalar_channels,
        len(gnn.layers),
        hidden,
        layer.phi.basis_width if layer.phi.mix is not None else None,
    )
    base_gnn.load_state_dict(gnn.state_dict())
    out = copy.deepcopy(frame)
    out.gnn = base_gnn.to(next(gnn.parameters()).dtype)
    return out


def interleaved(fns: dict, repeats: int) -> dict[str, float]:
    """Median CPU seconds of each callable, called in random order each round."""
    times = {k: [] for k in fns}
    for fn in fns.values():
        fn()
    for _ in range(repeats):
        for k in random.sample(list(fns), len(fns)):
            start = time.process_time()
            fns[k]()
            times[k].append(time.process_time() - start)
    return {k: statistics.median(v) for k, v in times.items()}


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Runs the comparisons and prints them; returns ``{name: after / before}``."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", required=True, help="commit to compare against")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--steps", type=int, default=32)
    parser.add_argument("--minibatch", type=int, default=2048)
    parser.add_argument("--repeats", type=int, default=8)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch, args.steps, args.minibatch, args.repeats = 4, 4, 16, 1
    tmp = tempfile.TemporaryDirectory()
    export_base(args.base, Path(tmp.name))
    sys.path.insert(0, tmp.name)
    mp_base = importlib.import_module("equievo_base.modules.message_passing")
    pipe = Pipeline("equievo", args.batch, args.steps, args.minibatch, 200, 2)
    try:
        batch, _ = pipe.collect(1)
        pipe.advantage(batch, 1)
    finally:
        pipe.close()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        flat = batch.reshape(-1)
        minibatch = flat[torch.randperm(flat.numel(), generator=torch.Generator().manual_seed(0))[: args.minibatch]]
        observation = batch[:, -1].exclude("next").clone()
        actor, critic, loss = pipe.loss.actor_network, pipe.loss.critic_network, pipe.loss
        old_loss = copy.deepcopy(loss)
        old_loss.actor_network.frame = base_frame(actor.frame, mp_base)
        old_loss.critic_network.frame = base_frame(critic.frame, mp_base)

        def step(module):
            out = module(minibatch)
            sum(v for k, v in out.items() if k.startswith("loss_")).backward()
            for p in module.parameters():
                p.grad = None
            return out

        def policy(a):
            with torch.inference_mode():
                return a(observation.clone(False))

        calls = {}
        hooks = [
            m.frame.register_forward_pre_hook(lambda mod, a, kw, n=n: calls.__setitem__(n, (a, kw)), with_kwargs=True)
            for n, m in (("actor", actor), ("critic", critic))
        ]
        new_out, old_out = step(loss), step(old_loss)
        for h in hooks:
            h.remove()
        print(f"base {args.base}; minibatch {minibatch.numel()}; CPU time, medians of {args.repeats}, 1 torch thread")
        diffs = {k: (new_out[k] - old_out[k]).detach().abs().item() for k in new_out.keys() if k.startswith("loss_")}
        print("largest loss difference after - before:", diffs)
        ratios = {}
        for name, new_frame, old_frame in (
            ("actor LRF fwd+bwd", actor.frame, old_loss.actor_network.frame),
            ("critic LRF fwd+bwd", critic.frame, old_loss.critic_network.frame),
        ):
            a, kw = calls["actor" if "actor" in name else "critic"]
            kw_old = kw

            def fwd_bwd(frame, kwargs, a=a):
                out = frame(*a, **kwargs)
                (out * torch.linspace(-1, 1, out.numel(), dtype=out.dtype).reshape(out.shape)).sum().backward()

            delta = (new_frame(*a, **kw) - old_frame(*a, **kw_old)).detach().abs()
            diff = float(delta.max()) if delta.numel() else 0.0
            t = interleaved(
                {
                    "before": lambda old_frame=old_frame, kw_old=kw_old: fwd_bwd(old_frame, kw_old),
                    "after": lambda new_frame=new_frame, kw=kw: fwd_bwd(new_frame, kw),
                },
                args.repeats,
            )
            ratios[name] = t["after"] / t["before"]
            print(
                f"{name:22s} before {t['before'] * 1e3:8.1f} ms  after {t['after'] * 1e3:8.1f} ms  "
                f"ratio {ratios[name]:.3f}  (max diff {diff:.1e})"
            )
        t = interleaved({"before": lambda: step(old_loss), "after": lambda: step(loss)}, args.repeats)
        ratios["PPO step"] = t["after"] / t["before"]
        print(
            f"{'PPO step fwd+bwd':22s} before {t['before'] * 1e3:8.1f} ms  after {t['after'] * 1e3:8.1f} ms  "
            f"ratio {ratios['PPO step']:.3f}"
        )
        old_actor = old_loss.actor_network
        t = interleaved({"before": lambda: policy(old_actor), "after": lambda: policy(actor)}, 6 * args.repeats)
        ratios["policy call"] = t["after"] / t["before"]
        print(
            f"{'policy call B=' + str(observation.numel()):22s} before {t['before'] * 1e3:8.2f} ms  after "
            f"{t['after'] * 1e3:8.2f} ms  ratio {ratios['policy call']:.3f}"
        )
    finally:
        torch.set_num_threads(threads)
        tmp.cleanup()
    return ratios


if __name__ == "__main__":
    main()
