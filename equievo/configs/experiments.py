"""The paper's experiments as data: which runs each figure needs, the claim, and the verdict rule.

An :class:`Experiment` names a training script, a task, seeds and an ordered mapping of
variants; a variant is a name for a list of Hydra overrides (:data:`VARIANTS`), the same
in every experiment, so a run is named ``<task>_<variant>_seed<k>`` and one run serves
every experiment that needs it (Fig. 7's ``equievo`` is Fig. 4's). Runs live in a flat
store, ``<root>/<preset>/<task>_<variant>_seed<k>`` (:meth:`Experiment.run_dir`).
Variants become the Hydra group ``variant`` (:func:`equievo.configs.groups.variant_node`),
so one ``--multirun`` sweep ``variant=a,b seed=0,1,2`` is the whole grid.

:func:`verdict` compares measured means with the claimed ordering (docs/experiments.md,
"Verdicts"). ``examples/experiments.py`` runs, tabulates and plots them.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Literal

from equievo.configs.fields import ConfigError

#: Variant name -> the overrides it adds to ``task=<task> seed=<k> preset=<preset>``.
#: The forward-reward weight 5 is the paper code's (paper §4.4, Fig. 9; docs/design.md §9;
#: ``task.forward_reward_weight``).
VARIANTS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "plain": ("method=plain",),
        "equi": ("method=equi",),
        "evo": ("method=evo",),
        "equievo": ("method=equievo",),
        "evo_dn": ("method=evo", "method.frame=goal"),
        "evo_hn": ("method=evo", "method.frame=heading"),
        "equievo_actor": ("method=equievo", "method.equi_actor_only=true"),
        "equievo_critic": ("method=equievo", "method.equi_critic_only=true"),
        "equievo_jsmlp": ("method=equievo", "method.jsmlp=true"),
        "evo_jsmlp": ("method=evo", "method.jsmlp=true"),
        "equievo_forward": ("method=equievo", "task.forward_reward_weight=5.0"),
        "evo_forward": ("method=evo", "task.forward_reward_weight=5.0"),
    }
)

Metric = Literal["eval_return", "win_rate", "morphology"]
Verdict = Literal["reproduced", "contradicted", "not at this budget"]
SCRIPTS: tuple[str, ...] = ("train", "train_sumo")
METRICS: tuple[str, ...] = ("eval_return", "win_rate", "morphology")
#: Default root of the run store (``<root>/<preset>/<run name>``).
DEFAULT_ROOT = "outputs/experiments"


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One figure of the paper as a grid of runs.

    Attributes:
        name: registry name, e.g. ``fig4_ant_navigation``.
        figure: where the paper shows it.
        script: ``train`` (``examples/train.py``) or ``train_sumo``.
        task: the task group option.
        variants: the variant names (keys of :data:`VARIANTS`), in table order.
        claim: the paper's claim, in words.
        ordering: the claimed order, best first, of some of ``variants`` (the others
            are shown for reference); empty: no ordering is claimed (pictures).
        metric: ``eval_return`` (final deterministic evaluation: return, and goals),
            ``win_rate`` (cross-method tournament) or ``morphology`` (pictures).
        preset: the default preset.
        seeds: the default seeds.
    """

    name: str
    figure: str
    script: Literal["train", "train_sumo"]
    task: str
    variants: tuple[str, ...]
    claim: str
    ordering: tuple[str, ...]
    metric: Metric
    preset: str = "quick"
    seeds: tuple[int, ...] = (0, 1, 2)

    def __post_init__(self) -> None:
        if self.script not in SCRIPTS:
            raise ConfigError(f"{self.name}.script: expected one of {SCRIPTS}, got {self.script!r}.")
        if self.metric not in METRICS:
            raise ConfigError(f"{self.name}.metric: expected one of {METRICS}, got {self.metric!r}.")
        unknown = [v for v in self.variants if v not in VARIANTS]
        if unknown:
            raise ConfigError(f"{self.name}.variants: unknown {unknown}, expected names of {sorted(VARIANTS)}.")
        outside = [v for v in self.ordering if v not in self.variants]
        if outside:
            raise ConfigError(f"{self.name}.ordering: {outside} are not variants of the experiment {self.variants}.")

    def run_name(self, variant: str, seed: int) -> str:
        """``<task>_<variant>_seed<seed>`` (``logging.exp_name`` of the run)."""
        return f"{self.task}_{variant}_seed{seed}"

    def run_dir(self, variant: str, seed: int, preset: str | None = None, root: str | Path = DEFAULT_ROOT) -> Path:
        """``<root>/<preset>/<run name>``."""
        return Path(root) / (preset or self.preset) / self.run_name(variant, seed)

    def overrides(
        self, variant: str, seed: int, preset: str | None = None, root: str | Path = DEFAULT_ROOT
    ) -> list[str]:
        """The training script's overrides of one run (as one command line, without Hydra's
        ``variant`` group): what ``variant=<name>`` in the sweep amounts to."""
        if variant not in self.variants:
            raise ConfigError(f"variant: {variant!r} is not a variant of {self.name}, expected one of {self.variants}.")
        return [
            f"task={self.task}",
            f"preset={preset or self.preset}",
            f"seed={seed}",
            *VARIANTS[variant],
            f"logging.output_dir={Path(root) / (preset or self.preset)}",
            f"logging.exp_name={self.run_name(variant, seed)}",
        ]


#: Name -> experiment, in the paper's order.
EXPERIMENTS: Mapping[str, Experiment] = MappingProxyType(
    {
        e.name: e
        for e in (
            Experiment(
                "fig4_ant_navigation",
                "Fig. 4a",
                "train",
                "ant_navigation",
                ("plain", "equi", "evo", "equievo"),
                "On Ant Navigation EquiEvoAnt > EvoAnt > EquiAnt > Ant (cumulative reward).",
                ("equievo", "evo", "equi", "plain"),
                "eval_return",
            ),
            Experiment(
                "fig4_humanoid_navigation",
                "Fig. 4b",
                "train",
                "humanoid_navigation",
                ("plain", "equi", "evo", "equievo"),
                "On Humanoid Navigation EquiEvo beats the others: EquiEvo > Equi > Humanoid > EvoHumanoid.",
                ("equievo", "equi", "plain", "evo"),
                "eval_return",
            ),
            Experiment(
                "fig5_ants_sumo",
                "Fig. 5",
                "train_sumo",
                "ants_sumo",
                ("plain", "equi", "evo", "equievo"),
                "EquiEvoAnt wins the sumo tournament; subequivariance matters more than evolution alone "
                "(EquiAnt > EvoAnt). Each method trains in self-play, then all play a cross-method tournament.",
                ("equievo", "equi", "evo"),
                "win_rate",
            ),
            Experiment(
                "fig7_frames",
                "Fig. 7",
                "train",
                "ant_navigation",
                ("equievo", "evo_dn", "evo_hn", "evo"),
                "The learned LRF beats the hand-crafted frames (Evo+DN: goal direction, Evo+HN: heading, the "
                "vectors treated as scalars); on Ant Navigation DN beats HN. Evo (no frame) for reference.",
                ("equievo", "evo_dn", "evo_hn"),
                "eval_return",
            ),
            Experiment(
                "fig8_equi_parts",
                "Fig. 8",
                "train",
                "ant_navigation",
                ("equievo", "equievo_actor", "equievo_critic", "evo"),
                "EquiEvo drops when either network loses subequivariance, more so without the actor's: "
                "EquiEvo > EquiActor > EquiCritic. Evo for reference.",
                ("equievo", "equievo_actor", "equievo_critic"),
                "eval_return",
            ),
            Experiment(
                "fig9_forward_reward",
                "Fig. 9",
                "train",
                "ant_navigation",
                ("equievo_forward", "evo_forward", "equievo"),
                "With the forward reward added (weight 5), EquiEvoAnt still beats EvoAnt. EquiEvo without it "
                "for reference (another reward: not ordered).",
                ("equievo_forward", "evo_forward"),
                "eval_return",
            ),
            Experiment(
                "jsmlp",
                "App. E.3, Fig. 12",
                "train",
                "ant_navigation",
                ("equievo", "equievo_jsmlp", "evo", "evo_jsmlp"),
                "Removing the joint-specific MLP helps: EquiEvo without JSMLP > with JSMLP (and beats every "
                "variant); Evo with and without JSMLP for reference.",
                ("equievo", "equievo_jsmlp"),
                "eval_return",
            ),
            Experiment(
                "fig10_morphology",
                "Figs. 10-11",
                "train",
                "ant_navigation",
                ("evo", "equievo", "equievo_forward"),
                "EquiEvoAnt evolves a radially symmetric body, EvoAnt an asymmetric, incomplete one; with the "
                "forward reward the body turns laterally symmetric (stronger front legs). Pictures of the bodies at "
                "25/50/75/100% of training, seeds 0 and 1.",
                (),
                "morphology",
                seeds=(0, 1),
            ),
        )
    }
)


def get_experiment(name: str) -> Experiment:
    """The experiment called ``name``.

    Raises:
        ConfigError: naming the valid experiments.
    """
    if name not in EXPERIMENTS:
        raise ConfigError(f"experiment: unknown {name!r}, expected one of {list(EXPERIMENTS)}.")
    return EXPERIMENTS[name]


@dataclasses.dataclass(frozen=True)
class Summary:
    """One variant's measured metric over its finished seeds.

    Attributes:
        mean: mean over seeds (``nan`` without any).
        std: sample standard deviation over seeds (``ddof=1``; ``nan`` below 2 seeds).
        n: number of finished seeds.
    """

    mean: float
    std: float
    n: int

    @property
    def stderr(self) -> float:
        """Standard error of the mean, ``std / sqrt(n)``."""
        return self.std / math.sqrt(self.n) if self.n >= 2 else math.nan

    @classmethod
    def of(cls, values: Sequence[float]) -> Summary:
        """Mean, sample std and count of ``values``."""
        n = len(values)
        mean = sum(values) / n if n else math.nan
        std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n >= 2 else math.nan
        return cls(mean, std, n)


def verdict(summaries: Mapping[str, Summary], ordering: Sequence[str], seeds: int) -> tuple[Verdict, str]:
    """Holds measured means against a claimed ordering (best first).

    For each adjacent pair ``a > b`` of the claim, ``d = mean_a - mean_b`` and the noise
    ``s = max(stderr_a, stderr_b)``:

    - ``reproduced``: every variant has all ``seeds`` finished and every ``d > s``;
    - ``contradicted``: all finished and some ``d < -s`` (reversed beyond the noise);
    - ``not at this budget``: otherwise (some ``|d| <= s``, fewer than ``seeds`` seeds
      finished, or fewer than 2, which gives no error bar).

    Args:
        summaries: variant -> its measured summary (missing variants count as unrun).
        ordering: the claimed order, best first (at least two variants).
        seeds: how many seeds each variant should have.

    Returns:
        ``(verdict, reason)``: the reason names the deciding pair or the missing runs.
    """
    if len(ordering) < 2:
        return "not at this budget", "no ordering is claimed"
    counts = {v: summaries[v].n if v in summaries else 0 for v in ordering}
    short = [f"{v} ({n}/{seeds})" for v, n in counts.items() if n < seeds]
    if short:
        return "not at this budget", f"runs missing: {', '.join(short)} seeds finished"
    if min(counts.values()) < 2:
        return "not at this budget", "fewer than 2 seeds per variant: no error bar"
    pairs = []
    for a, b in itertools.pairwise(ordering):
        d, s = summaries[a].mean - summaries[b].mean, max(summaries[a].stderr, summaries[b].stderr)
        pairs.append((a, b, d, s))
    reversed_ = [p for p in pairs if p[2] < -p[3]]
    if reversed_:
        a, b, d, s = reversed_[0]
        return "contradicted", f"{b} beats {a} by {-d:.4g} > noise {s:.4g} (larger standard error)"
    inside = [p for p in pairs if not p[2] > p[3]]
    if inside:
        a, b, d, s = inside[0]
        return "not at this budget", f"{a} - {b} = {d:.4g}, inside the noise {s:.4g} (larger standard error)"
    return "reproduced", "every adjacent pair differs in the claimed direction by more than the larger standard error"
