"""The paper's experiments: run a grid through Hydra's launcher, then its status, table and plots.

Run it as::

    python examples/experiments.py list
    python examples/experiments.py status fig4_ant_navigation
    python examples/experiments.py run fig4_ant_navigation                 # quick preset, seeds 0,1,2
    python examples/experiments.py run fig7_frames preset=standard seeds=0,1 chunk=5
    python examples/experiments.py run fig4_ant_navigation launcher=submitit_slurm hydra.launcher.partition=cpu
    python examples/experiments.py table fig4_ant_navigation               # markdown + json, with a verdict
    python examples/experiments.py plot fig4_ant_navigation x=wall smooth=3  # into <root>/quick/reports/figures
    python examples/experiments.py report all store=docs/runs/experiments_quick out=docs/figures
    python examples/experiments.py --help                                  # every key, with its help

Commands: ``list``; ``status <exp>`` (done / partial / missing per run, with frames);
``run <exp>``; ``table <exp>``; ``plot <exp>`` (training curves; for
``fig10_morphology`` pictures of the evolved bodies over training); ``report <exp>|all``
(tables, curves and ``claims.md``, every claim with its measured result and verdict,
from the runs there are). Tables give mean ± sample std (``ddof=1``) over seeds; curves
are drawn with ``equievo.analysis`` (the grouping and axis of ``plot.py``). Arguments
(``key=value``; ``--help`` lists them):
    preset: the preset of the runs. Default: the experiment's (``quick``).
    seeds: comma-separated seeds. Default: the experiment's (``0,1,2``).
    variants: comma-separated subset of the experiment's variants. Default: all.
    root: the run store. Default ``outputs/experiments``; runs are
        ``<root>/<preset>/<task>_<variant>_seed<k>``, shared between experiments.
    store: the directory of the runs themselves, instead of ``<root>/<preset>``
        (e.g. ``docs/runs/experiments_quick``).
    chunk: ``run`` trains at most this many iterations per run and invocation (0: to
        the end); run again to continue. Default 0.
    rounds: ``run`` repeats the sweep up to this many times while runs are unfinished
        (with ``chunk``: round-robin over the grid). Default 1.
    launcher: Hydra's launcher: ``basic`` (in-process, one run after another),
        ``submitit_local`` or ``submitit_slurm`` (``pip install equievo[cluster]``).
    episodes: matches per pair in the Ants Sumo tournament (``fig5_ants_sumo``). Default 10.
    metric: the curve ``plot`` draws. Default ``train/episode_return``.
    x: the curve's axis, ``frames``, ``wall`` (training wall-clock time), ``cpu`` (the
        training process's CPU seconds, immune to a shared machine's load) or ``iteration``.
    smooth: trailing moving average over this many iterations (0: off). Default 0.
    out: where ``table`` and ``plot`` write. Default ``<store>/reports`` (table),
        ``<store>/reports/figures`` (plot and report: PNG and PDF).
Any other ``key=value`` with a dot (``collector.num_threads=1``,
``hydra.launcher.timeout_min=600``) goes to the training script as a Hydra override.

``run`` is one ``--multirun`` sweep of the training script, ``variant=<all> seed=<all>``,
with ``resume=auto``: inside each job a finished run (``eval.json``) is skipped, a partial
one (``checkpoints/last.pt``) continues exactly, a missing one starts. For
``fig5_ants_sumo``, once a seed's four self-play runs are finished, their side-0 agents
play a cross-method tournament (``examples/tournament.py``). docs/experiments.md has the
recipes and the verdict rule.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from equievo.analysis import AGGREGATE, Run, RunGroup, group_runs, run_record
from equievo.analysis.figures import output_paths, plot_groups
from equievo.analysis.runs import AXES
from equievo.configs import make_config, run_state
from equievo.configs.experiments import DEFAULT_ROOT, EXPERIMENTS, Experiment, Summary, get_experiment, verdict
from equievo.utils.checkpoint import load_checkpoint
from equievo.utils.cli import help_text, wants_help

log = logging.getLogger("equievo.experiments")

EXAMPLES = Path(__file__).resolve().parent
COMMANDS = ("list", "status", "run", "table", "plot", "report")
#: key -> (default, one-line help); ``--help`` lists them.
ARGUMENTS = {
    "preset": ("", "preset of the runs (default: the experiment's, quick)"),
    "seeds": ("", "comma-separated seeds (default: the experiment's, 0,1,2)"),
    "variants": ("", "comma-separated subset of the experiment's variants (default: all)"),
    "root": (DEFAULT_ROOT, "the run store; runs are <root>/<preset>/<task>_<variant>_seed<k>"),
    "store": ("", "the directory holding the runs themselves, instead of <root>/<preset> (e.g. docs/runs/...)"),
    "chunk": ("0", "run: at most this many iterations per run and invocation (0: to the end)"),
    "rounds": ("1", "run: repeat the sweep up to this many times while runs are unfinished"),
    "launcher": ("basic", "run: Hydra's launcher, basic, submitit_local or submitit_slurm"),
    "episodes": ("10", "run: matches per pair in the Ants Sumo tournament (fig5_ants_sumo)"),
    "metric": ("train/episode_return", "plot: the logged curve to draw"),
    "x": ("frames", f"plot: x axis, one of {list(AXES)} (wall: training wall-clock time; cpu: its CPU seconds)"),
    "smooth": ("0", "plot: trailing moving average over this many iterations (0: off)"),
    "out": ("", "table: directory (default <store>/reports); plot: figure directory (default <store>/reports/figures)"),
}
DEFAULTS = {k: d for k, (d, _) in ARGUMENTS.items()}
USAGE = (
    f"usage: experiments.py {{{'|'.join(COMMANDS)}}} [experiment] [key=value ...]  "
    f"(report: an experiment or all; experiments: {', '.join(EXPERIMENTS)})"
)


def parse(argv: list[str]) -> tuple[str, Experiment | None, dict[str, str], list[str]]:
    """``(command, experiment, arguments, overrides for the training script)``; ``report all``
    gives no experiment."""
    if wants_help(argv):
        print(
            help_text(
                USAGE,
                ARGUMENTS,
                "Any other key=value with a dot goes to the training script as a Hydra "
                "override (collector.num_threads=1, hydra.launcher.timeout_min=600).",
            )
        )
        raise SystemExit(0)
    if not argv or argv[0] not in COMMANDS:
        raise SystemExit(USAGE)
    command, rest = argv[0], argv[1:]
    exp = None
    if command == "report" and rest and rest[0] == "all":
        rest = rest[1:]
    elif command != "list":
        if not rest or "=" in rest[0]:
            raise SystemExit(f"experiments.py {command}: name an experiment, one of {list(EXPERIMENTS)}")
        exp, rest = get_experiment(rest[0]), rest[1:]
    args, overrides = dict(DEFAULTS), []
    for item in rest:
        key, sep, value = item.partition("=")
        if sep and key in DEFAULTS:
            args[key] = value
        elif sep and "." in key:
            overrides.append(item)
        else:
            raise SystemExit(f"experiments.py: unknown argument {item!r}; {USAGE}")
    return command, exp, args, overrides


def grid(exp: Experiment, args: dict[str, str]) -> tuple[str, list[int], list[str]]:
    """``(preset, seeds, variants)`` of this invocation."""
    seeds = [int(s) for s in args["seeds"].split(",")] if args["seeds"] else list(exp.seeds)
    variants = args["variants"].split(",") if args["variants"] else list(exp.variants)
    unknown = [v for v in variants if v not in exp.variants]
    if unknown:
        raise SystemExit(f"experiments.py: variants {unknown} are not in {exp.name}, expected some of {exp.variants}")
    return args["preset"] or exp.preset, seeds, variants


def store_dir(exp: Experiment, args: dict[str, str]) -> Path:
    """The directory holding the runs: ``store=``, else ``<root>/<preset>``."""
    return Path(args["store"]) if args["store"] else Path(args["root"]) / (args["preset"] or exp.preset)


def run_dir(exp: Experiment, args: dict[str, str], variant: str, seed: int) -> Path:
    """``<store>/<task>_<variant>_seed<k>``."""
    return store_dir(exp, args) / exp.run_name(variant, seed)


# ---- status --------------------------------------------------------------------------


def run_status(exp: Experiment, variant: str, seed: int, args: dict[str, str], overrides=()) -> dict:
    """One run's state, iteration and frames (done: from ``eval.json``; partial: ``last.pt``)."""
    preset, root = args["preset"] or exp.preset, args["root"]
    directory = run_dir(exp, args, variant, seed)
    state = run_state(directory)
    run_overrides = [o for o in overrides if not o.lstrip("+~").startswith("hydra")]  # the launcher's, not the run's
    planned = make_config([*exp.overrides(variant, seed, preset, root), *run_overrides], exp.script)
    if exp.script == "train_sumo":  # the arena collects both sides' transitions (selfplay.side_samples)
        import train_sumo  # examples/train_sumo.py, with the MuJoCo stack: only for the sumo grid

        planned = train_sumo.collection(planned)
    planned = planned.collector
    row = {
        "run": directory.name,
        "variant": variant,
        "seed": seed,
        "state": state,
        "iteration": 0,
        "frames": 0,
        "iterations": planned.iterations,
        "budget_frames": planned.total_frames,
    }
    if state == "done":
        result = json.loads((directory / "eval.json").read_text())
        row.update(iteration=result.get("iteration", 0), frames=result.get("frames", 0))
    elif state == "partial":
        checkpoint = load_checkpoint(directory / "checkpoints" / "last.pt", required=("iteration", "frames"))
        row.update(iteration=checkpoint["iteration"], frames=checkpoint["frames"])
    return row


def status(exp: Experiment, args: dict[str, str], overrides=()) -> list[dict]:
    preset, seeds, variants = grid(exp, args)
    return [run_status(exp, v, s, args, overrides) for v in variants for s in seeds]


def status_lines(exp: Experiment, rows: list[dict]) -> str:
    lines = [
        f"{exp.name} ({exp.figure}): {sum(r['state'] == 'done' for r in rows)}/{len(rows)} runs done",
        "| run | state | iteration | frames |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {r['run']} | {r['state']} | {r['iteration']}/{r['iterations']} | {r['frames']}/{r['budget_frames']} |"
        for r in rows
    ]
    return "\n".join(lines)


# ---- run -----------------------------------------------------------------------------


def sweep_command(exp: Experiment, args: dict[str, str], overrides=()) -> list[str]:
    """The training script's ``--multirun`` command line of the grid."""
    preset, seeds, variants = grid(exp, args)
    command = [
        sys.executable,
        str(EXAMPLES / f"{exp.script}.py"),
        "--multirun",
        f"variant={','.join(variants)}",
        f"seed={','.join(map(str, seeds))}",
        f"task={exp.task}",
        f"preset={preset}",
        f"logging.output_dir={store_dir(exp, args)}",
        "resume=auto",
        f"chunk={int(args['chunk'])}",
    ]
    if args["launcher"] != "basic":
        command.append(f"hydra/launcher={args['launcher']}")
    return [*command, *overrides]


def run(exp: Experiment, args: dict[str, str], overrides=()) -> list[dict]:
    """Sweeps the grid (``rounds`` times at most, while runs are unfinished); returns the status."""
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(EXAMPLES.parent), os.environ.get("PYTHONPATH")]))
    )
    for round_ in range(max(1, int(args["rounds"]))):
        if all(r["state"] == "done" for r in status(exp, args, overrides)):
            break
        command = sweep_command(exp, args, overrides)
        log.info("round %d: %s", round_ + 1, " ".join(command))
        subprocess.run(command, env=env, check=True)
    if exp.metric == "win_rate":
        tournaments(exp, args, overrides)
    return status(exp, args, overrides)


def tournament_dir(exp: Experiment, args: dict[str, str], seed: int) -> Path:
    """``<store>/reports/<experiment>/tournament_seed<k>``."""
    return store_dir(exp, args) / "reports" / exp.name / f"tournament_seed{seed}"


def tournaments(exp: Experiment, args: dict[str, str], overrides=()) -> None:
    """For every seed whose runs are all finished: the cross-method tournament (once)."""
    import tournament  # examples/tournament.py

    preset, seeds, variants = grid(exp, args)
    for seed in seeds:
        out = tournament_dir(exp, args, seed)
        dirs = [run_dir(exp, args, v, seed) for v in variants]
        if (out / "tournament.json").exists() or any(run_state(d) != "done" for d in dirs):
            continue
        checkpoints = ",".join(str(d / "checkpoints" / "last.pt") for d in dirs)
        tournament.main([f"checkpoints={checkpoints}", f"episodes={args['episodes']}", f"out={out}"])
        (out / "variants.json").write_text(json.dumps(variants))


def tournament_win_rate(result: dict, index: int) -> float:
    """A player's win rate against the others: as agent 0 (its row) and agent 1 (its column)."""
    n = len(result["players"])
    rates = [(result["win_rate"][index][j] + result["lose_rate"][j][index]) / 2 for j in range(n) if j != index]
    return float(np.mean(rates)) if rates else float("nan")


# ---- table ---------------------------------------------------------------------------


def measurements(exp: Experiment, args: dict[str, str]) -> dict[str, dict[str, list[float]]]:
    """Variant -> metric -> one value per finished seed (``return``, ``goals``, ``frames``
    from ``eval.json``; ``win_rate`` from the tournaments)."""
    preset, seeds, variants = grid(exp, args)
    values: dict[str, dict[str, list[float]]] = {v: {"seeds": []} for v in variants}
    for variant in variants:
        for seed in seeds:
            directory = run_dir(exp, args, variant, seed)
            if run_state(directory) != "done":
                continue
            result = json.loads((directory / "eval.json").read_text())
            if exp.metric == "win_rate":
                path = tournament_dir(exp, args, seed) / "tournament.json"
                names = tournament_dir(exp, args, seed) / "variants.json"
                if not path.exists() or variant not in json.loads(names.read_text()):
                    continue
                index = json.loads(names.read_text()).index(variant)
                values[variant].setdefault("win_rate", []).append(
                    tournament_win_rate(json.loads(path.read_text()), index)
                )
            else:
                values[variant].setdefault("return", []).append(result["return_mean"])
                values[variant].setdefault("goals", []).append(result["goals_mean"])
            values[variant].setdefault("frames", []).append(result["frames"])
            values[variant]["seeds"].append(seed)
    return values


def variant_groups(exp: Experiment, args: dict[str, str]) -> dict[str, RunGroup]:
    """Variant -> the group of its runs (``equievo.analysis.grouping``, the grouping of
    ``plot.py`` and ``summarize.py``), for the variants with a run holding ``config.json``.

    Raises:
        SystemExit: if a variant's runs are not one group (e.g. runs of two presets or
            other overrides under the variant's names), naming the groups.
    """
    _, seeds, variants = grid(exp, args)
    found = {
        v: [Run.read(d) for s in seeds if ((d := run_dir(exp, args, v, s)) / "config.json").exists()] for v in variants
    }
    groups = group_runs([r for runs in found.values() for r in runs])
    result = {}
    for variant, runs in found.items():
        mine = [g for g in groups if any(r.path in {m.path for m in g.runs} for r in runs)]
        if len(mine) > 1:
            raise SystemExit(
                f"experiments.py: the runs of variant {variant!r} are {len(mine)} different "
                f"configurations, expected one: {[(g.label, [str(r.path) for r in g.runs]) for g in mine]}"
            )
        if mine:
            result[variant] = mine[0]
    return result


def table(exp: Experiment, args: dict[str, str]) -> dict:
    """Per variant: mean and sample std over seeds, frames, seeds done; the claim and the verdict."""
    preset, seeds, _ = grid(exp, args)
    values = measurements(exp, args)
    labels = {v: g.label for v, g in variant_groups(exp, args).items()}
    key = "win_rate" if exp.metric == "win_rate" else "return"
    rows, summaries = [], {}
    for variant, found in values.items():
        summary = Summary.of(found.get(key, []))
        summaries[variant] = summary
        rows.append(
            {
                "variant": variant,
                "label": labels.get(variant, variant),
                "seeds_done": found["seeds"],
                "frames": sorted(set(found.get("frames", []))),
                **{
                    name: {"mean": Summary.of(v).mean, "std": Summary.of(v).std, "values": v}
                    for name, v in found.items()
                    if name not in ("seeds", "frames")
                },
            }
        )
    outcome, reason = (
        verdict(summaries, exp.ordering, len(seeds)) if exp.ordering else ("not at this budget", "pictures")
    )
    _, _, variants = grid(exp, args)
    records = [
        {"variant": v, **run_record(Run.read(d))}
        for v in variants
        for s in seeds
        if ((d := run_dir(exp, args, v, s)) / "config.json").exists()
    ]
    return {
        "experiment": exp.name,
        "figure": exp.figure,
        "preset": preset,
        "task": exp.task,
        "metric": key,
        "claim": exp.claim,
        "ordering": list(exp.ordering),
        "verdict": outcome,
        "reason": reason,
        "rows": rows,
        "aggregate": AGGREGATE,
        "runs": records,
    }


def _number(value, digits: int = 4) -> str:
    return "-" if value is None else f"{value:.{digits}g}"


def runs_markdown(records: list[dict]) -> str:
    """One line per run: its final deterministic evaluation, its body size, its training frames
    and seconds (wall-clock; CPU where logged), and the first frame and second at which a
    training episode reached a goal."""
    lines = [
        "| run | eval return | eval goals | eval length | body nodes | frames | training s | CPU s "
        "| first goal: frame, s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        goal = r["first_goal"]
        first = "none" if goal is None else f"{goal['frames']:,.0f}, {goal['wall_s']:.0f}"
        cpu = "-" if r.get("cpu_s") is None else f"{r['cpu_s']:.0f}"
        lines.append(
            f"| {r['run']} | {_number(r['return'])} | {_number(r['goals'], 3)} | {_number(r['length'])} | "
            f"{_number(r['nodes'], 3)} | {r['frames']:,.0f} | {r['wall_s']:.0f} | {cpu} | {first} |"
        )
    return "\n".join(lines)


def markdown(result: dict, seeds: int) -> str:
    """The table as markdown (std: sample standard deviation over the finished seeds)."""

    def cell(row, name):
        if name not in row:
            return "-"
        return (
            f"{row[name]['mean']:.4g} ± {row[name]['std']:.3g}"
            if len(row[name]["values"]) > 1
            else f"{row[name]['mean']:.4g}"
        )

    names = ["win_rate"] if result["metric"] == "win_rate" else ["return", "goals"]
    lines = [
        f"### {result['experiment']} ({result['figure']}, {result['task']}, preset {result['preset']})",
        "",
        "| variant | method | seeds done | frames per run | " + " | ".join(f"{n} (mean ± std)" for n in names) + " |",
        "|---" * (4 + len(names)) + "|",
    ]
    for row in result["rows"]:
        frames = ", ".join(f"{f:,}" for f in row["frames"]) or "-"
        lines.append(
            f"| {row['variant']} | {row.get('label', row['variant'])} | {len(row['seeds_done'])}/{seeds} | {frames} | "
            + " | ".join(cell(row, n) for n in names)
            + " |"
        )
    lines += [
        "",
        f"± : {AGGREGATE}.",
        "",
        f"Claim: {result['claim']}",
        f"Claimed order: {' > '.join(result['ordering']) or '(none)'}",
        f"Verdict: **{result['verdict']}** ({result['reason']})",
        "",
    ]
    if result.get("runs"):
        lines += [
            "Per run (eval: the final deterministic evaluation; first goal: the first iteration in which a "
            "training episode reached a goal, its frames and training seconds):",
            "",
            runs_markdown(result["runs"]),
            "",
        ]
    return "\n".join(lines)


def write_table(exp: Experiment, args: dict[str, str]) -> tuple[str, dict]:
    result = table(exp, args)
    preset, seeds, _ = grid(exp, args)
    text = markdown(result, len(seeds))
    out = Path(args["out"]) if args["out"] else store_dir(exp, args) / "reports"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{exp.name}.md").write_text(text)
    (out / f"{exp.name}.json").write_text(json.dumps(result, indent=2))
    return text, result


# ---- plot ----------------------------------------------------------------------------


def figure_dir(exp: Experiment, args: dict[str, str]) -> Path:
    """``out=``, else ``<store>/reports/figures`` (next to the runs)."""
    return Path(args["out"]) if args["out"] else store_dir(exp, args) / "reports" / "figures"


def plot_curves(exp: Experiment, args: dict[str, str]) -> Path:
    """Mean and sample std over seeds of ``metric`` per variant (``equievo.analysis.figures``),
    on the ``x=`` axis; writes ``<exp>_<metric>.png`` and ``.pdf``; returns the PNG."""
    preset, _, _ = grid(exp, args)
    groups = list(variant_groups(exp, args).values())
    if args["x"] not in AXES:
        raise SystemExit(f"experiments.py: x: expected one of {list(AXES)}, got {args['x']!r}")
    out = figure_dir(exp, args) / f"{exp.name}_{args['metric'].replace('/', '_')}.png"
    try:
        return plot_groups(
            groups,
            args["metric"],
            out,
            axis=args["x"],
            window=int(args["smooth"]),
            title=f"{exp.name} ({exp.figure}, preset {preset})",
        )[0]
    except ValueError as error:
        raise SystemExit(f"experiments.py plot: no run of {exp.name} logged {args['metric']!r} yet ({error})") from None


def checkpoint_at(directory: Path, fraction: float) -> Path | None:
    """The ``iter_XXXX.pt`` nearest to ``fraction`` of the run's iterations."""
    found = sorted(directory.glob("checkpoints/iter_*.pt"))
    if not found:
        return None
    last = int(found[-1].stem.split("_")[1])
    return min(found, key=lambda p: abs(int(p.stem.split("_")[1]) - fraction * last))


def evolved_body(checkpoint_path: Path):
    """The body a checkpoint's actor designs with mean actions (seed 12345), as an RGB picture."""
    from utils_train import make_env

    from equievo import keys
    from equievo.configs import config_from_dict
    from equievo.evaluation import record_episode
    from equievo.policy_loading import make_networks

    checkpoint = load_checkpoint(checkpoint_path, required=("config", "actor"))
    cfg = config_from_dict(checkpoint["config"])
    env = make_env(cfg, 1, 12345)
    actor, _ = make_networks(cfg, env)
    actor.load_state_dict(checkpoint["actor"])
    actor.eval()
    design_steps = (cfg.task.structure_steps + cfg.task.attribute_steps) if cfg.method.evolve else 0
    _, last = record_episode(env, actor, max_steps=design_steps + 1, width=8, height=8, every=10**9)
    picture = env.base_env.render_morphology(last[keys.MORPHOLOGY][0], width=320, height=240)
    env.close()
    return picture


def plot_morphologies(exp: Experiment, args: dict[str, str], fractions=(0.25, 0.5, 0.75, 1.0)) -> Path:
    """Figs. 10-11: one row per run, one column per training fraction, of the evolved body."""
    import matplotlib.pyplot as plt

    preset, seeds, variants = grid(exp, args)
    runs = [(v, s) for v in variants for s in seeds if (run_dir(exp, args, v, s) / "checkpoints").exists()]
    if not runs:
        raise SystemExit(f"experiments.py plot: no run of {exp.name} has checkpoints yet")
    fig, axes = plt.subplots(len(runs), len(fractions), figsize=(3 * len(fractions), 2.4 * len(runs)), squeeze=False)
    for row, (variant, seed) in enumerate(runs):
        for col, fraction in enumerate(fractions):
            ax = axes[row][col]
            ax.axis("off")
            path = checkpoint_at(run_dir(exp, args, variant, seed), fraction)
            if path is not None:
                ax.imshow(evolved_body(path))
                ax.set_title(f"{variant} s{seed} {path.stem}", fontsize=8)
    fig.tight_layout()
    out, *others = output_paths(figure_dir(exp, args) / f"{exp.name}.png")
    out.parent.mkdir(parents=True, exist_ok=True)
    for path in (out, *others):
        fig.savefig(path, dpi=150)
    plt.close(fig)
    return out


def final_body(directory: Path):
    """The body a finished run controlled in its final evaluation (``eval.json``'s first
    ``bodies`` entry), rendered in its task scene from the run's ``config.json``; ``None``
    when the run has no such record (unfinished, or older than the record)."""
    from utils_train import make_env

    from equievo.configs import config_from_dict
    from equievo.envs import Morphology

    path = directory / "eval.json"
    bodies = json.loads(path.read_text()).get("bodies") if path.exists() else None
    if not bodies:
        return None
    cfg = config_from_dict(json.loads((directory / "config.json").read_text()))
    env = make_env(cfg, 1, 12345)
    try:
        body = Morphology.from_dict(bodies[0], max_nodes=cfg.task.max_nodes)
        return env.base_env.render_morphology(body, width=320, height=240), body.num_nodes
    finally:
        env.close()


def plot_final_bodies(exp: Experiment, args: dict[str, str]) -> Path | None:
    """Figs. 10-11 from the logs alone: one picture per finished run of each evolving
    variant (a row per variant with a finished run, a column per seed), drawn from ``eval.json``; ``None``
    when no run holds a body record, and for the two-agent experiments (their ``eval.json``
    holds both agents' bodies per match). Writes ``<exp>_bodies.png`` and ``.pdf``."""
    import matplotlib.pyplot as plt

    if exp.script != "train":  # Ants Sumo: two bodies per match and no single-body scene to draw them in
        return None
    _, seeds, variants = grid(exp, args)
    evolving = [v for v in variants if make_config(exp.overrides(v, 0)).method.evolve]
    pictures = {(v, s): final_body(run_dir(exp, args, v, s)) for v in evolving for s in seeds}
    evolving = [v for v in evolving if any(pictures[(v, s)] is not None for s in seeds)]  # rows with a picture
    if not evolving:
        return None
    fig, axes = plt.subplots(len(evolving), len(seeds), figsize=(3 * len(seeds), 2.4 * len(evolving)), squeeze=False)
    for row, variant in enumerate(evolving):
        for col, seed in enumerate(seeds):
            ax = axes[row][col]
            ax.axis("off")
            picture = pictures[(variant, seed)]
            if picture is not None:
                ax.imshow(picture[0])
                ax.set_title(f"{variant} seed {seed}: {picture[1]} nodes", fontsize=8)
    fig.tight_layout()
    out, *others = output_paths(figure_dir(exp, args) / f"{exp.name}_bodies.png")
    out.parent.mkdir(parents=True, exist_ok=True)
    for path in (out, *others):
        fig.savefig(path, dpi=150)
    plt.close(fig)
    return out


# ---- report ------------------------------------------------------------------------


def claims_markdown(results: list[dict], skipped: dict[str, str]) -> str:
    """One row per experiment: the paper's claim, the measured means and the verdict."""
    lines = [
        "# The paper's claims at this budget",
        "",
        f"Final deterministic evaluation (sumo: tournament win rate), {AGGREGATE}. Written by "
        "`python examples/experiments.py report all`; per-experiment tables in `<experiment>.md`.",
        "",
        "| experiment | paper | claim | result | verdict |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        cells = []
        for row in r["rows"]:
            found = row.get(r["metric"])
            if found is None:
                continue
            spread = f" ± {found['std']:.3g}" if len(found["values"]) > 1 else ""
            cells.append(f"{row.get('label', row['variant'])} {found['mean']:.4g}{spread} (n={len(found['values'])})")
        frames = sorted({f for row in r["rows"] for f in row["frames"]})
        budget = f"; {', '.join(f'{f:,}' for f in frames)} frames per run" if frames else ""
        lines.append(
            f"| `{r['experiment']}` | {r['figure']} | {r['claim']} | {'; '.join(cells) or '-'}{budget} | "
            f"**{r['verdict']}** ({r['reason']}) |"
        )
    lines += [
        f"| `{name}` | {get_experiment(name).figure} | {get_experiment(name).claim} | - | {why} |"
        for name, why in skipped.items()
    ]
    return "\n".join(lines) + "\n"


def report(exp: Experiment | None, args: dict[str, str]) -> str:
    """Tables, curves (and Fig. 10's pictures) of one experiment or of all, from the runs
    there are, and ``claims.md``: every claim, measured mean ± sample std, verdict."""
    experiments = [exp] if exp is not None else list(EXPERIMENTS.values())
    results, skipped, written = [], {}, []
    for e in experiments:
        e_args = {**args, "out": ""}
        if e.metric == "morphology":
            _, seeds, variants = grid(e, e_args)
            if not any((run_dir(e, e_args, v, s) / "checkpoints").exists() for v in variants for s in seeds):
                skipped[e.name] = f"not redrawn: no checkpoints under {store_dir(e, e_args)}"
                continue
            written.append(plot_morphologies(e, {**e_args, "out": args["out"]}))
            continue
        if not variant_groups(e, e_args):
            skipped[e.name] = f"not run: no run under {store_dir(e, e_args)}"
            continue
        text, result = write_table(e, e_args)
        results.append(result)
        written.append(store_dir(e, e_args) / "reports" / f"{e.name}.md")
        written.append(plot_curves(e, {**e_args, "out": args["out"]}))
        bodies = plot_final_bodies(e, {**e_args, "out": args["out"]})
        if bodies is not None:
            written.append(bodies)
    store = store_dir(experiments[0], args)
    (store / "reports").mkdir(parents=True, exist_ok=True)
    claims = store / "reports" / "claims.md"
    claims.write_text(claims_markdown(results, skipped))
    return "\n".join([*map(str, written), str(claims), *(f"{n}: {why}" for n, why in skipped.items())])


def main(argv: list[str]) -> object:
    command, exp, args, overrides = parse(argv)
    if command == "report":
        return report(exp, args)
    if command == "list":
        return "\n".join(
            f"{e.name}: {e.figure}, {e.script} {e.task}, variants {', '.join(e.variants)}; claim: {e.claim}"
            for e in EXPERIMENTS.values()
        )
    if command == "status":
        return status_lines(exp, status(exp, args, overrides))
    if command == "run":
        return status_lines(exp, run(exp, args, overrides))
    if command == "table":
        return write_table(exp, args)[0]
    if exp.metric == "morphology":
        return plot_morphologies(exp, args)
    return plot_curves(exp, args)


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    sys.path.insert(0, str(EXAMPLES))
    print(main(sys.argv[1:]))
