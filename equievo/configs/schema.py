"""The whole training run's config: one documented dataclass per section, and their checks.

These dataclasses are Hydra's structured-config schema (registered in
:mod:`equievo.configs.groups`): OmegaConf checks every key and type against them while
composing, and building the object (:func:`equievo.configs.make_config`) runs each
section's ``__post_init__``, which checks every value against its declared range
(:mod:`equievo.configs.fields`) and the cross-field rules, naming the key.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from equievo.configs.fields import ConfigError, check_section, setting
from equievo.configs.task import TASK_ATTRIBUTE_LOG_STD, TWO_PLAYER_TASKS, NavigationConfig, TaskConfig
from equievo.methods import FRAMES, METHOD_NAMES, METHODS

PRESET_NAMES: tuple[str, ...] = ("paper", "standard", "quick", "tiny")
#: ``logging.backend`` names (``csv`` is always written).
LOGGER_BACKENDS: tuple[str, ...] = ("csv", "wandb", "tensorboard")


@dataclasses.dataclass
class MethodConfig:
    """Which method and ablation switches (paper §4.2, §4.4, App. E.2); ``method=<name>`` sets the first three.

    Attributes:
        name: ``plain`` (neither), ``equi`` (subequivariance only), ``evo`` (design
            stages only) or ``equievo`` (both).
        evolve: run the structure and attribute stages.
        frame: the frame the networks canonicalise by: ``learned`` (the LRF),
            ``goal`` or ``heading`` (hand-crafted, Evo+DN / Evo+HN) or ``none``.
        equi_actor_only: only the actor uses the frame (EquiActor ablation).
        equi_critic_only: only the critic uses the frame (EquiCritic ablation).
        jsmlp: add the joint-specific MLP head.
    """

    name: str = setting("equievo", choices=METHOD_NAMES)
    evolve: bool = True
    frame: str = setting("learned", choices=FRAMES)
    equi_actor_only: bool = False
    equi_critic_only: bool = False
    jsmlp: bool = False

    def __post_init__(self) -> None:
        check_section(self, "method")
        if self.equi_actor_only and self.equi_critic_only:
            raise ConfigError("method.equi_actor_only and method.equi_critic_only: at most one may be true.")
        if self.frame == "none" and (self.equi_actor_only or self.equi_critic_only):
            raise ConfigError(
                f"method.equi_actor_only / equi_critic_only need a frame, got method.frame='none' "
                f"(method {self.name!r})."
            )

    @property
    def actor_frame(self) -> str:
        """The frame the actor uses."""
        return "none" if self.equi_critic_only else self.frame

    @property
    def critic_frame(self) -> str:
        """The frame the critic uses."""
        return "none" if self.equi_actor_only else self.frame


@dataclasses.dataclass
class NetworkConfig:
    """Network sizes (paper Table 2).

    Attributes:
        structure_hidden: topological GNN widths of the structure head.
        attribute_hidden: topological GNN widths of the attribute head.
        control_hidden: topological GNN widths of the control head.
        vector_channels: vector channels of the geometric (LRF) GNN layers.
        scalar_channels: scalar channels of the geometric (LRF) GNN layers.
        value_hidden: GNN widths of the critic.
        value_mlp: MLP widths of the critic's head.
        control_log_std: initial log standard deviation of the control Gaussian.
        attribute_log_std: initial log standard deviation of the attribute Gaussian;
            ``None`` (the default): the task's (``task.TASK_ATTRIBUTE_LOG_STD``: Ant
            Navigation -2.3, sigma 0.1, both reference codebases; Humanoid Navigation and
            Ants Sumo log 0.2, the paper's code's DevPolicy). ``Config.attribute_log_std()``
            resolves it.
        plain_network: the network of ``method=plain`` (the fixed-body baseline): ``mlp``
            (the paper's code's: an MLP on the flattened state, ``equievo.modules.flat_mlp``)
            or ``gnn`` (the GraphConv networks without a frame, equievo before issue 18).
        parity: reflections, physically (``"physical"``: a mirrored scene gets the
            mirrored action and the same value) or formally as the paper
            (``"paper"``); docs/design.md "Reflections".
    """

    structure_hidden: tuple[int, ...] = setting((64, 64, 64), ge=1)
    attribute_hidden: tuple[int, ...] = setting((64, 64, 64), ge=1)
    control_hidden: tuple[int, ...] = setting((64, 64, 64), ge=1)
    vector_channels: tuple[int, ...] = setting((16, 16, 16), ge=1)
    scalar_channels: tuple[int, ...] = setting((32, 32, 32), ge=1)
    value_hidden: tuple[int, ...] = setting((64, 64, 64), ge=1)
    value_mlp: tuple[int, ...] = setting((512, 256), ge=1)
    control_log_std: float = setting(0.0)
    attribute_log_std: float | None = setting(None)
    parity: str = setting("physical", choices=("physical", "paper"))
    plain_network: str = setting("mlp", choices=("mlp", "gnn"))

    def __post_init__(self) -> None:
        check_section(self, "network")


@dataclasses.dataclass
class PPOConfig:
    """PPO hyper-parameters (paper §4.2, Table 2).

    Attributes:
        lr_policy: policy learning rate.
        lr_value: value learning rate.
        clip_epsilon: ratio clip.
        gamma: discount.
        lmbda: GAE lambda.
        epochs: optimisation epochs per batch.
        minibatch_size: samples per gradient step.
        max_grad_norm: gradient-norm clip per optimiser.
        entropy_coef: entropy bonus (all stages).
        critic_coef: value-loss weight.
        loss_critic_type: value-loss distance.
        normalize_advantage: standardise advantages (over ``advantage_scope``).
        advantage_scope: ``batch`` (the paper's code, ``estimate_advantages``: once over
            the whole batch of the iteration, each Ants Sumo side over its own) or
            ``minibatch`` (TorchRL's ``ClipPPOLoss``: per minibatch, equievo before issue 18).
        clip_value: value clipping around the stored value, ``None`` disables it.
        update_threads: torch intra-op threads of GAE and the PPO epochs (collection keeps
            ``collector.torch_threads``). 2 by default, both cores of the project's
            machine: measured idle, 1.5-1.6x faster updates than 1 thread
            (``benchmarks/train_throughput.py --update-threads 1 2``); on a machine whose
            cores are busy with other work, 1 can be faster (thread barriers).
        critic_thread: run the critic's loss term, forward and backward, in a worker
            thread beside the actor's terms, one torch thread each
            (:func:`equievo.objectives.ppo_update`; the actor and critic share no
            parameter, so the step's gradients are those of the plain step). ``true``
            needs ``update_threads >= 2`` (it uses two cores). ``null`` (the default):
            on for a graph-network critic (every method but ``plain`` with
            ``network.plain_network=mlp``) when ``update_threads >= 2``, off otherwise
            (``examples/utils_train.py::use_critic_thread``). Measured on the idle 2-core
            machine (``benchmarks/roofline.py``): equievo's PPO step 0.76x the time of the
            2-thread plain step, plain's MLP 1.14x (hence off for it).
        keep_freed_memory: keep freed heap blocks in the training process for reuse
            (:func:`equievo.utils.allocator.keep_freed_memory`, glibc only): the update's
            big per-edge tensors then stop page-faulting (about 20-30k minor faults per
            equievo minibatch otherwise). Same numbers; the process keeps its peak heap.
    """

    lr_policy: float = setting(5e-5, gt=0)
    lr_value: float = setting(3e-4, gt=0)
    clip_epsilon: float = setting(0.2, gt=0)
    gamma: float = setting(0.995, ge=0, le=1)
    lmbda: float = setting(0.95, ge=0, le=1)
    epochs: int = setting(10, ge=1)
    minibatch_size: int = setting(2048, ge=1)
    max_grad_norm: float = setting(40.0, gt=0)
    entropy_coef: float = setting(0.0, ge=0)
    critic_coef: float = setting(0.5, ge=0)
    loss_critic_type: str = setting("l2", choices=("l2", "smooth_l1"))
    normalize_advantage: bool = True
    advantage_scope: str = setting("batch", choices=("batch", "minibatch"))
    clip_value: float | None = setting(None, gt=0)
    update_threads: int = setting(2, ge=1)
    critic_thread: bool | None = setting(None)
    keep_freed_memory: bool = setting(True)

    def __post_init__(self) -> None:
        check_section(self, "ppo")
        if self.critic_thread is True and self.update_threads < 2:
            raise ConfigError(
                f"ppo.critic_thread: runs the actor and the critic on one thread each, expected "
                f"ppo.update_threads >= 2, got {self.update_threads}."
            )


@dataclasses.dataclass
class CollectorConfig:
    """Data collection.

    Attributes:
        num_envs: scenes stepped together (the env batch size ``B``).
        frames_per_batch: transitions per iteration (a multiple of ``num_envs``).
        iterations: collect-and-update iterations.
        num_threads: physics threads (MuJoCo steps the batch from a thread pool; per
            worker with ``kind=ray``).
        torch_threads: torch intra-op threads. 1 by default: the networks' tensors are
            small, and on a 2-core machine with other load, 2 torch threads were
            measured up to 45x slower per policy step than 1 (thread barriers).
        kind: ``local`` (one collector in this process) or ``ray`` (TorchRL's
            ``RayCollector``, ``pip install equievo[ray]``; :mod:`equievo.collectors`).
        workers: remote collectors with ``kind=ray``, each stepping
            ``num_envs / workers`` scenes (``num_envs`` must be a multiple of it).
        ray_address: the Ray cluster to attach to (``ray.init(address=...)``, e.g.
            ``auto`` or ``ray://<head>:10001``); empty: attach to the Ray this process
            already runs, else start a local one.
        worker_cpus: CPUs Ray reserves for each worker.
    """

    num_envs: int = setting(50, ge=1)
    frames_per_batch: int = setting(50_000, ge=1)
    iterations: int = setting(500, ge=1)
    num_threads: int = setting(2, ge=1)
    torch_threads: int = setting(1, ge=1)
    kind: str = setting("local", choices=("local", "ray"))
    workers: int = setting(2, ge=1)
    ray_address: str = ""
    worker_cpus: float = setting(1.0, gt=0)

    def __post_init__(self) -> None:
        check_section(self, "collector")
        if self.frames_per_batch % self.num_envs:
            raise ConfigError(
                f"collector.frames_per_batch: expected a positive multiple of collector.num_envs "
                f"({self.num_envs}), got {self.frames_per_batch}."
            )
        if self.kind == "ray" and self.num_envs % self.workers:
            raise ConfigError(
                f"collector.num_envs: collector.kind='ray' splits the envs over collector.workers "
                f"({self.workers}), expected a multiple of it, got {self.num_envs}."
            )

    @property
    def frames_per_env(self) -> int:
        """Time steps ``T`` of one batch per env."""
        return self.frames_per_batch // self.num_envs

    @property
    def total_frames(self) -> int:
        """Transitions over the whole run."""
        return self.frames_per_batch * self.iterations


@dataclasses.dataclass
class SelfPlayConfig:
    """Two-player training (Ants Sumo, ``examples/train_sumo.py``).

    Attributes:
        opponent_method: the method of side 1 (``plain``, ``equi``, ``evo`` or
            ``equievo``; its ablation switches at their defaults); empty: the same
            method config as side 0 (``method``). ``opponent_method=`` on the command
            line is short for ``selfplay.opponent_method=``.
        delta: opponents are drawn uniformly from the newest ``1 - delta`` of the other
            side's past snapshots (Bansal et al. 2018's delta-uniform; CompetEvo: 0.5).
        side_samples: ``full`` (the paper's code: each learner collects its own batch):
            each side learns from ``collector.frames_per_batch`` transitions of its own
            learner per iteration, so one iteration steps ``2 * collector.num_envs``
            scenes for ``2 * collector.frames_per_batch`` frames; ``half``: one batch of
            ``collector.frames_per_batch`` split between the sides (equievo before issue 18).
        opponent_draw: ``episode`` (the paper's code: every episode draws its opponent
            snapshot, ``SelfPlayPolicy(pool=...)``) or ``iteration`` (one opponent per side
            for a whole batch, equievo before issue 18).
    """

    opponent_method: str = setting("", choices=("", *METHOD_NAMES))
    delta: float = setting(0.5, ge=0, lt=1)
    side_samples: str = setting("full", choices=("full", "half"))
    opponent_draw: str = setting("episode", choices=("episode", "iteration"))

    def __post_init__(self) -> None:
        check_section(self, "selfplay")

    def side_methods(self, method: MethodConfig) -> tuple[MethodConfig, MethodConfig]:
        """The method configs of side 0 (``method``) and side 1."""
        if not self.opponent_method:
            return method, dataclasses.replace(method)
        return method, MethodConfig(**METHODS[self.opponent_method])


@dataclasses.dataclass
class LoggingConfig:
    """Where results go and how often.

    Attributes:
        backend: the loggers, one name or a list (``logging.backend=[csv,wandb]``) of
            :data:`LOGGER_BACKENDS`: ``csv`` is always written (the project's tools read
            it) and implied; ``wandb`` and ``tensorboard`` (TorchRL's loggers) are added
            beside it. Stored as a tuple, ``csv`` first.
        output_dir: root directory of runs (logs, checkpoints, videos).
        exp_name: run name; empty means ``<task>_<method>_seed<seed>``.
        wandb_project: wandb project name.
        wandb_offline: keep wandb offline (sync later with ``wandb sync``).
        wandb_group: wandb run group (empty: none), e.g. one per experiment.
        wandb_tags: wandb run tags.
        wandb_entity: wandb entity (user or team; empty: the account's default).
        checkpoint_every: iterations between checkpoints (one is always written at the end).
        progress_bar: show a tqdm progress bar.
        eval_episodes: deterministic evaluation episodes at the end (and at each
            ``eval_every``).
        eval_every: iterations between deterministic evaluations during training (0, the
            default: only the final one; an evaluation runs ``eval_episodes`` whole
            episodes, as long as a few iterations of a small preset). Logged under
            ``eval/`` at that iteration; the evaluation env has its own seed and the RNG
            states are restored, so the trained weights do not change. ``examples/train.py``
            (single-agent tasks).
        log_video: also film one deterministic episode after the final evaluation and send
            it to the loggers (``eval/video``: the CSV logger's ``videos/``, W&B,
            TensorBoard; a backend that cannot take it is named in a warning).
    """

    backend: Any = ("csv",)  # a name or a list of names: Hydra takes both (normalised below)
    output_dir: str = "outputs"
    exp_name: str = ""
    wandb_project: str = "equievo"
    wandb_offline: bool = True
    wandb_group: str = ""
    wandb_tags: tuple[str, ...] = ()
    wandb_entity: str = ""
    checkpoint_every: int = setting(10, ge=1)
    progress_bar: bool = True
    eval_episodes: int = setting(5, ge=1)
    eval_every: int = setting(0, ge=0)
    log_video: bool = False

    def __post_init__(self) -> None:
        names = [self.backend] if isinstance(self.backend, str) else list(self.backend)
        unknown = [n for n in names if n not in LOGGER_BACKENDS]
        if unknown or not all(isinstance(n, str) for n in names):
            raise ConfigError(
                f"logging.backend: expected one of {list(LOGGER_BACKENDS)} or a list of them, got {self.backend!r}."
            )
        self.backend = ("csv", *dict.fromkeys(n for n in names if n != "csv"))
        check_section(self, "logging")


@dataclasses.dataclass
class Config:
    """A whole training run; build it with :func:`equievo.configs.make_config` (or Hydra).

    Attributes:
        preset: the preset the run started from (``preset=<name>`` selects the group,
            :data:`equievo.configs.groups.PRESETS`).
        seed: the run's seed.
        device: torch device of the networks, the loss and the update (GAE and PPO):
            ``cpu``, ``cuda``, ``cuda:<index>`` or ``auto`` (``cuda`` when available).
            The env (MuJoCo) always steps on the CPU; the collector runs the policy on
            this device and stores the batch there (:func:`equievo.collectors.resolve_device`).
        resume: the checkpoint this run continues from (``resume=<path>``): its saved
            config is used, and the other ``key=value`` overrides apply on top; empty
            for a fresh run. ``resume=auto`` decides from the run directory
            (``<logging.output_dir>/<run name>``), the same under any Hydra launcher: a
            finished run (``eval.json``) is skipped, a partial one (``checkpoints/last.pt``)
            continues with its saved config, a missing one starts fresh
            (:func:`equievo.configs.build.auto_resume`).
        chunk: train at most this many iterations in this invocation (0: to the end).
            A run stopped early writes ``checkpoints/last.pt`` and no ``eval.json``;
            resuming it gives bitwise the weights of the uninterrupted run, whose final
            evaluation happens once all ``collector.iterations`` are done.
        task: the environment: the chosen task's section (an instance of its class in
            :data:`equievo.configs.task.TASK_CONFIGS`; Ant Navigation's by default).
        method: the method and its ablation switches.
        network: network sizes.
        ppo: PPO hyper-parameters.
        collector: data collection.
        selfplay: two-player training (Ants Sumo).
        logging: output and logging.
    """

    preset: str = setting("quick", choices=PRESET_NAMES)
    seed: int = setting(0, ge=0)
    device: str = "cpu"
    resume: str = ""
    chunk: int = setting(0, ge=0)
    task: TaskConfig = dataclasses.field(default_factory=NavigationConfig)
    method: MethodConfig = dataclasses.field(default_factory=MethodConfig)
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    collector: CollectorConfig = dataclasses.field(default_factory=CollectorConfig)
    selfplay: SelfPlayConfig = dataclasses.field(default_factory=SelfPlayConfig)
    logging: LoggingConfig = dataclasses.field(default_factory=LoggingConfig)

    def __post_init__(self) -> None:
        check_section(self, "")
        c, p, t, m = self.collector, self.ppo, self.task, self.method
        checks = [
            (
                p.minibatch_size <= c.frames_per_batch,
                f"ppo.minibatch_size: expected in [1, collector.frames_per_batch={c.frames_per_batch}], "
                f"got {p.minibatch_size}.",
            ),
            (
                t.root_max_children != 0 or t.initial_morphology != "atomic" or not m.evolve or t.structure_steps == 0,
                "task.root_max_children: the atomic start (task.initial_morphology='atomic') can only grow "
                "from its root, expected > 0 or None, got 0.",
            ),
            (
                t.name not in TWO_PLAYER_TASKS or c.num_envs % 2 == 0,
                f"collector.num_envs: task {t.name!r} splits the envs into two halves (one per learning side), "
                f"expected an even number, got {c.num_envs}.",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)

    def attribute_log_std(self) -> float:
        """``network.attribute_log_std``, or the task's (``TASK_ATTRIBUTE_LOG_STD``) where it is ``None``."""
        value = self.network.attribute_log_std
        return TASK_ATTRIBUTE_LOG_STD[self.task.name] if value is None else float(value)

    @property
    def run_name(self) -> str:
        """``logging.exp_name`` or ``<task>_<method>[_vs_<opponent_method>]_seed<seed>``."""
        versus = f"_vs_{self.selfplay.opponent_method}" if self.selfplay.opponent_method else ""
        return self.logging.exp_name or f"{self.task.name}_{self.method.name}{versus}_seed{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        """A plain nested dict of primitives (tuples as lists), e.g. for checkpoints and loggers."""

        def plain(value):
            if isinstance(value, dict):
                return {k: plain(v) for k, v in value.items()}
            if isinstance(value, (list, tuple)):
                return [plain(v) for v in value]
            return value

        return plain(dataclasses.asdict(self))
