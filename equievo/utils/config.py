"""The configuration of a training run: one documented object, built from the command line.

``make_config(["task=ant_navigation", "method=equievo", "preset=quick",
"ppo.lr_policy=1e-4"])`` builds a :class:`Config` in four layers, each overriding the
one before:

1. the dataclass defaults below (paper Table 2 where the paper gives a value);
2. the task group: ``task=<name>`` picks the task's defaults from :data:`TASKS`;
3. the preset: ``preset=<name>`` applies :data:`PRESETS` (``quick`` by default), then
   the task's corrections to it (:data:`TASK_PRESETS`);
4. the method: ``method=<name>`` applies :data:`METHODS`;
5. every other ``key=value`` (dotted for sections: ``ppo.epochs=4``), converted to
   the field's type.

Unknown tasks, methods, presets or keys, and values of the wrong type, raise
:class:`~equievo.utils.overrides.ConfigError` listing the valid choices.
``Config.to_dict()`` gives a plain nested dict (for checkpoints and loggers) and
``Config.from_dict()`` reads it back.
"""

from __future__ import annotations

import dataclasses
from types import MappingProxyType
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

from equievo.utils.overrides import (
    ConfigError,
    dataclass_from_dict,
    parse_overrides,
    set_from_text,
    set_value,
)

MethodName = Literal["plain", "equi", "evo", "equievo"]
FrameKind = Literal["learned", "goal", "heading", "none"]
StartKind = Literal["paper_code", "transform2act", "rest_pose"]

#: Named control starts (SPEC §7): root height, its noise and the joint noise.
#: ``paper_code``: the paper's code registers the root at z = 0.75 and does not reset the
#: body after the design steps (no joint noise); ``transform2act``: z = 0.4 +- 0.1 and
#: +-0.1 uniform noise on joint positions and velocities.
STARTS: Mapping[str, Mapping[str, float]] = MappingProxyType({
    "paper_code": MappingProxyType({"start_height": 0.75, "start_height_noise": 0.0, "init_noise": 0.0}),
    "transform2act": MappingProxyType({"start_height": 0.4, "start_height_noise": 0.1, "init_noise": 0.1}),
    # Humanoid Navigation: the body standing on its rest pose (raised by the env's
    # start_lift clearance), +-0.01 joint noise as gymnasium's humanoid reset.
    "rest_pose": MappingProxyType({"start_height": 0.0, "start_height_noise": 0.0, "init_noise": 0.01}),
})


@dataclasses.dataclass
class TaskConfig:
    """The environment and its reward (SPEC §7); a task's registry entry sets defaults.

    Attributes:
        name: the task's registry name (see :data:`TASKS`).
        max_nodes: padded node count ``N`` of every graph.
        max_control_steps: control steps per episode (1000 for navigation).
        timestep: physics timestep in seconds.
        frame_skip: physics steps per control step.
        structure_steps: structure-transform steps per episode (0: attributes only).
        attribute_steps: attribute-transform steps per episode.
        max_depth: most bodies on a root-to-leaf path, root included (structure
            transform).
        max_children: most children of a non-root node (structure transform).
        root_max_children: most children of the root (structure transform); ``None``:
            the rule of ``initial_morphology`` (``presets.START_STRUCTURE_RULES``:
            0 for ``four_leg``, 4 for ``atomic``).
        min_remove_depth: least depth of a removable leaf; ``None``: the rule of
            ``initial_morphology`` (2 for ``four_leg``, so its legs stay; 1 for
            ``atomic``).
        hip_hinges: hinges of a new child of the root: ``pitch`` (one hinge per joint,
            both reference codebases) or ``yaw_pitch`` (two, like a gym ant hip).
        bone_plane: attribute bone edits in the horizontal plane (``xy``, the paper's
            code) or in 3D (``xyz``, Transform2Act).
        bone_bound: ``(low, high)`` of every edited bone component (m).
        radius_bounds: ``(low, high)`` limb capsule radius (m).
        gear_bounds: ``(low, high)`` hinge gear.
        attribute_mode: the attribute transform: ``transform2act`` (bounded edits of
            bone, radius and gear; Ant Navigation) or ``competevo`` (per-part scales of
            the template; Humanoid Navigation, as the paper's code).
        size_scale: ``competevo`` mode: bone length and radius scale by
            ``1 + size_scale * s``, ``s`` in [-1, 1] (Humanoid Navigation: 0.3).
        gear_scale: ``competevo`` mode: gears scale by ``1 + gear_scale * s``.
        initial_morphology: morphology preset design stages start from: ``four_leg``
            (the paper's code) or ``atomic`` (the torso alone, the paper's text).
        fixed_morphology: morphology preset used by methods that do not evolve.
        goal_distance: ``(low, high)`` of the uniform goal distance.
        goal_radius: distance at which a goal counts as reached.
        success_reward: reward for reaching a goal.
        distance_weight: weight of the decrease in goal distance per second.
        ctrl_cost_weight: weight of the squared-action cost.
        survive_reward: reward per control step alive.
        forward_reward_weight: weight of ``heading . velocity`` (0 disables; the
            paper's forward-reward ablation uses 5).
        healthy_z: ``(low, high)`` torso height bounds; leaving them terminates.
        contact_cost_weight: weight of the summed squared external contact forces
            (Humanoid Navigation only: 0.5e-6; other tasks have no contact term and
            refuse a non-zero value).
        contact_cost_max: cap of the contact cost (Humanoid Navigation).
        start: the named control start (:data:`STARTS`) that fills the three fields
            below where they are ``None``.
        start_height: root height at the start of control (m, absolute); a body is
            always raised to clear both its rest height and ``healthy_z[0]``.
        start_height_noise: half-width of the uniform noise on ``start_height``.
        init_noise: half-width of the uniform noise on the initial joint state.
        arena_radius: Ants Sumo: ``(low, high)`` of the ring radius drawn per episode (m).
        win_reward: Ants Sumo: paid to the winner (the sumo task reuses
            ``ctrl_cost_weight`` and ``survive_reward`` for its control and survive terms).
        lose_penalty: Ants Sumo: subtracted from the loser.
        draw_penalty: Ants Sumo: subtracted from both agents on a draw or time limit.
        push_weight: Ants Sumo: weight of ``-exp(-|p_opp|)``.
        move_weight: Ants Sumo: weight of the velocity towards the opponent.
        dense_anneal_iterations: Ants Sumo: CompetEvo's dense-to-sparse annealing: the
            reward of iteration ``i`` (from 1) is ``alpha * dense + (1 - alpha) * sparse``
            with ``alpha = max(1 - (i - 1) / dense_anneal_iterations, 0)``; 0 disables it
            (the plain sum of every term).
    """

    name: str = "ant_navigation"
    max_nodes: int = 32
    max_control_steps: int = 1000
    timestep: float = 0.003
    frame_skip: int = 5
    structure_steps: int = 5
    attribute_steps: int = 1
    max_depth: int = 4
    max_children: int = 2
    root_max_children: int | None = None
    min_remove_depth: int | None = None
    hip_hinges: Literal["pitch", "yaw_pitch"] = "pitch"
    bone_plane: Literal["xy", "xyz"] = "xy"
    bone_bound: tuple[float, ...] = (-0.4, 0.4)
    radius_bounds: tuple[float, ...] = (0.03, 0.10)
    gear_bounds: tuple[float, ...] = (20.0, 400.0)
    attribute_mode: Literal["transform2act", "competevo"] = "transform2act"
    size_scale: float = 0.5
    gear_scale: float = 0.4
    initial_morphology: str = "four_leg"
    fixed_morphology: str = "ant"
    goal_distance: tuple[float, ...] = (3.0, 4.0)
    goal_radius: float = 0.5
    success_reward: float = 1000.0
    distance_weight: float = 10.0
    ctrl_cost_weight: float = 0.01
    survive_reward: float = 1.0
    forward_reward_weight: float = 0.0
    healthy_z: tuple[float, ...] = (0.28, 0.8)
    contact_cost_weight: float = 0.0
    contact_cost_max: float = 10.0
    start: StartKind = "paper_code"
    start_height: float | None = None
    start_height_noise: float | None = None
    init_noise: float | None = None
    arena_radius: tuple[float, ...] = (2.5, 4.5)
    win_reward: float = 2000.0
    lose_penalty: float = 2000.0
    draw_penalty: float = 1000.0
    push_weight: float = 10.0
    move_weight: float = 10.0
    dense_anneal_iterations: int = 0

    def structure_rules(self) -> dict[str, int]:
        """The structure stage's limits: explicit fields win, ``None`` takes the start's rule."""
        from equievo.envs.presets import START_STRUCTURE_RULES

        rules = START_STRUCTURE_RULES.get(self.initial_morphology, {"root_max_children": 4, "min_remove_depth": 1})
        out = {"max_depth": self.max_depth, "max_children": self.max_children}
        for name in ("root_max_children", "min_remove_depth"):
            value = getattr(self, name)
            out[name] = rules[name] if value is None else value
        return out

    def start_state(self) -> dict[str, float]:
        """``start_height``, ``start_height_noise`` and ``init_noise``: explicit fields win over ``start``."""
        named = STARTS[self.start]
        return {name: named[name] if getattr(self, name) is None else getattr(self, name) for name in named}


@dataclasses.dataclass
class MethodConfig:
    """Which method and ablation switches (SPEC §8); ``method=<name>`` sets the first two.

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

    name: MethodName = "equievo"
    evolve: bool = True
    frame: FrameKind = "learned"
    equi_actor_only: bool = False
    equi_critic_only: bool = False
    jsmlp: bool = False

    @property
    def actor_frame(self) -> FrameKind:
        """The frame the actor uses."""
        return "none" if self.equi_critic_only else self.frame

    @property
    def critic_frame(self) -> FrameKind:
        """The frame the critic uses."""
        return "none" if self.equi_actor_only else self.frame


@dataclasses.dataclass
class NetworkConfig:
    """Network sizes (paper Table 2, SPEC §5).

    Attributes:
        structure_hidden: topological GNN widths of the structure head.
        attribute_hidden: topological GNN widths of the attribute head.
        control_hidden: topological GNN widths of the control head.
        vector_channels: vector channels of the geometric (LRF) GNN layers.
        scalar_channels: scalar channels of the geometric (LRF) GNN layers.
        value_hidden: GNN widths of the critic.
        value_mlp: MLP widths of the critic's head.
        control_log_std: initial log standard deviation of the control Gaussian.
        attribute_log_std: initial log standard deviation of the attribute Gaussian
            (both reference codebases: -2.3, sigma 0.1).
        parity: reflections, physically (``"physical"``: a mirrored scene gets the
            mirrored action and the same value) or formally as the paper
            (``"paper"``); docs/design.md "Reflections".
    """

    structure_hidden: tuple[int, ...] = (64, 64, 64)
    attribute_hidden: tuple[int, ...] = (64, 64, 64)
    control_hidden: tuple[int, ...] = (64, 64, 64)
    vector_channels: tuple[int, ...] = (16, 16, 16)
    scalar_channels: tuple[int, ...] = (32, 32, 32)
    value_hidden: tuple[int, ...] = (64, 64, 64)
    value_mlp: tuple[int, ...] = (512, 256)
    control_log_std: float = 0.0
    attribute_log_std: float = -2.3
    parity: Literal["physical", "paper"] = "physical"


@dataclasses.dataclass
class PPOConfig:
    """PPO hyper-parameters (paper Table 2, SPEC §6).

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
        normalize_advantage: standardise advantages per minibatch.
        clip_value: value clipping around the stored value, ``None`` disables it.
    """

    lr_policy: float = 5e-5
    lr_value: float = 3e-4
    clip_epsilon: float = 0.2
    gamma: float = 0.995
    lmbda: float = 0.95
    epochs: int = 10
    minibatch_size: int = 2048
    max_grad_norm: float = 40.0
    entropy_coef: float = 0.0
    critic_coef: float = 0.5
    loss_critic_type: Literal["l2", "smooth_l1"] = "l2"
    normalize_advantage: bool = True
    clip_value: float | None = None


@dataclasses.dataclass
class CollectorConfig:
    """Data collection.

    Attributes:
        num_envs: scenes stepped together (the env batch size ``B``).
        frames_per_batch: transitions per iteration (a multiple of ``num_envs``).
        iterations: collect-and-update iterations.
        device: torch device of the networks and the collector.
        num_threads: physics threads (MuJoCo steps the batch from a thread pool).
        torch_threads: torch intra-op threads. 1 by default: the networks' tensors are
            small, and on a 2-core machine with other load, 2 torch threads were
            measured up to 45x slower per policy step than 1 (thread barriers).
    """

    num_envs: int = 50
    frames_per_batch: int = 50_000
    iterations: int = 500
    device: str = "cpu"
    num_threads: int = 2
    torch_threads: int = 1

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
    """

    opponent_method: Literal["", "plain", "equi", "evo", "equievo"] = ""
    delta: float = 0.5

    def side_methods(self, method: MethodConfig) -> tuple[MethodConfig, MethodConfig]:
        """The method configs of side 0 (``method``) and side 1."""
        if not self.opponent_method:
            return method, dataclasses.replace(method)
        return method, MethodConfig(**METHODS[self.opponent_method])


@dataclasses.dataclass
class LoggingConfig:
    """Where results go and how often.

    Attributes:
        backend: ``csv`` (no account needed) or ``wandb``.
        output_dir: root directory of runs (logs, checkpoints, videos).
        exp_name: run name; empty means ``<task>_<method>_seed<seed>``.
        wandb_project: wandb project name.
        wandb_offline: keep wandb offline (sync later with ``wandb sync``).
        checkpoint_every: iterations between checkpoints (one is always written at the end).
        progress_bar: show a tqdm progress bar.
        eval_episodes: deterministic evaluation episodes at the end.
    """

    backend: Literal["csv", "wandb"] = "csv"
    output_dir: str = "outputs"
    exp_name: str = ""
    wandb_project: str = "equievo"
    wandb_offline: bool = True
    checkpoint_every: int = 10
    progress_bar: bool = True
    eval_episodes: int = 5


@dataclasses.dataclass
class Config:
    """A whole training run; build it with :func:`make_config`.

    Attributes:
        preset: the preset the run started from (see :data:`PRESETS`).
        seed: the run's seed.
        task: the environment.
        method: the method and its ablation switches.
        network: network sizes.
        ppo: PPO hyper-parameters.
        collector: data collection.
        selfplay: two-player training (Ants Sumo).
        logging: output and logging.
    """

    preset: str = "quick"
    seed: int = 0
    task: TaskConfig = dataclasses.field(default_factory=TaskConfig)
    method: MethodConfig = dataclasses.field(default_factory=MethodConfig)
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    collector: CollectorConfig = dataclasses.field(default_factory=CollectorConfig)
    selfplay: SelfPlayConfig = dataclasses.field(default_factory=SelfPlayConfig)
    logging: LoggingConfig = dataclasses.field(default_factory=LoggingConfig)

    @property
    def run_name(self) -> str:
        """``logging.exp_name`` or ``<task>_<method>[_vs_<opponent_method>]_seed<seed>``."""
        versus = f"_vs_{self.selfplay.opponent_method}" if self.selfplay.opponent_method else ""
        return self.logging.exp_name or f"{self.task.name}_{self.method.name}{versus}_seed{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        """A plain nested dict of primitives (tuples as lists), e.g. for checkpoints."""

        def plain(value):
            if isinstance(value, dict):
                return {k: plain(v) for k, v in value.items()}
            if isinstance(value, (list, tuple)):
                return [plain(v) for v in value]
            return value

        return plain(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Config:
        """Reads a dict written by :meth:`to_dict`, checking keys and types.

        Raises:
            ConfigError: on an unknown key, a bad value or an invalid combination.
        """
        config = dataclass_from_dict(cls, data)
        config.validate()
        return config

    def validate(self) -> None:
        """Checks cross-field constraints.

        Raises:
            ConfigError: naming the offending fields and values.
        """
        c, p, t, m = self.collector, self.ppo, self.task, self.method
        checks = [
            (t.name in TASKS, f"task.name: unknown task {t.name!r}; choose one of {sorted(TASKS)}."),
            (self.preset in PRESETS, f"preset: unknown preset {self.preset!r}; choose one of {sorted(PRESETS)}."),
            (c.num_envs >= 1, f"collector.num_envs: expected >= 1, got {c.num_envs}."),
            (c.frames_per_batch % c.num_envs == 0 and c.frames_per_batch > 0,
             f"collector.frames_per_batch: expected a positive multiple of collector.num_envs "
             f"({c.num_envs}), got {c.frames_per_batch}."),
            (c.iterations >= 1, f"collector.iterations: expected >= 1, got {c.iterations}."),
            (1 <= p.minibatch_size <= c.frames_per_batch,
             f"ppo.minibatch_size: expected in [1, collector.frames_per_batch={c.frames_per_batch}], "
             f"got {p.minibatch_size}."),
            (p.epochs >= 1, f"ppo.epochs: expected >= 1, got {p.epochs}."),
            (0 <= p.gamma <= 1 and 0 <= p.lmbda <= 1,
             f"ppo.gamma, ppo.lmbda: expected in [0, 1], got {p.gamma}, {p.lmbda}."),
            (p.lr_policy > 0 and p.lr_value > 0,
             f"ppo.lr_policy, ppo.lr_value: expected > 0, got {p.lr_policy}, {p.lr_value}."),
            (p.clip_epsilon > 0, f"ppo.clip_epsilon: expected > 0, got {p.clip_epsilon}."),
            (not (m.equi_actor_only and m.equi_critic_only),
             "method.equi_actor_only and method.equi_critic_only: at most one may be true."),
            (m.frame != "none" or not (m.equi_actor_only or m.equi_critic_only),
             f"method.equi_actor_only / equi_critic_only need a frame, got method.frame='none' "
             f"(method {m.name!r})."),
            (len(t.goal_distance) == 2 and 0 <= t.goal_distance[0] <= t.goal_distance[1],
             f"task.goal_distance: expected (low, high) with 0 <= low <= high, got {t.goal_distance}."),
            (len(t.healthy_z) == 2 and t.healthy_z[0] < t.healthy_z[1],
             f"task.healthy_z: expected (low, high) with low < high, got {t.healthy_z}."),
            (t.max_control_steps >= 1, f"task.max_control_steps: expected >= 1, got {t.max_control_steps}."),
            (t.root_max_children != 0 or t.initial_morphology != "atomic" or not m.evolve
             or t.structure_steps == 0,
             "task.root_max_children: the atomic start (task.initial_morphology='atomic') can only grow "
             "from its root, expected > 0 or None, got 0."),
            (t.min_remove_depth is None or t.min_remove_depth >= 1,
             f"task.min_remove_depth: expected >= 1 or None, got {t.min_remove_depth}."),
            (t.root_max_children is None or t.root_max_children >= 0,
             f"task.root_max_children: expected >= 0 or None, got {t.root_max_children}."),
            (all(len(b) == 2 and b[0] < b[1] for b in (t.bone_bound, t.radius_bounds, t.gear_bounds))
             and t.radius_bounds[0] > 0 and t.gear_bounds[0] > 0,
             f"task.bone_bound, task.radius_bounds, task.gear_bounds: expected (low, high) with low < high "
             f"(positive for radius and gear), got {t.bone_bound}, {t.radius_bounds}, {t.gear_bounds}."),
            (t.contact_cost_weight == 0 or t.name in CONTACT_TASKS,
             f"task.contact_cost_weight: only {sorted(CONTACT_TASKS)} have a contact term, "
             f"expected 0 for task {t.name!r}, got {t.contact_cost_weight}."),
            (t.contact_cost_weight >= 0 and t.contact_cost_max >= 0,
             f"task.contact_cost_weight, task.contact_cost_max: expected >= 0, "
             f"got {t.contact_cost_weight}, {t.contact_cost_max}."),
            (t.structure_steps == 0 or t.name not in ATTRIBUTE_ONLY_TASKS,
             f"task.structure_steps: task {t.name!r} evolves attributes only, expected 0, "
             f"got {t.structure_steps}."),
            (0 <= t.size_scale < 1 and 0 <= t.gear_scale < 1,
             f"task.size_scale, task.gear_scale: expected in [0, 1), got {t.size_scale}, {t.gear_scale}."),
            (len(t.arena_radius) == 2 and 0 < t.arena_radius[0] <= t.arena_radius[1],
             f"task.arena_radius: expected (low, high) with 0 < low <= high, got {t.arena_radius}."),
            (min(t.win_reward, t.lose_penalty, t.draw_penalty, t.push_weight, t.move_weight) >= 0,
             f"task.win_reward, lose_penalty, draw_penalty, push_weight, move_weight: expected >= 0, got "
             f"{t.win_reward}, {t.lose_penalty}, {t.draw_penalty}, {t.push_weight}, {t.move_weight}."),
            (t.dense_anneal_iterations >= 0,
             f"task.dense_anneal_iterations: expected >= 0, got {t.dense_anneal_iterations}."),
            (t.name not in TWO_PLAYER_TASKS or c.num_envs % 2 == 0,
             f"collector.num_envs: task {t.name!r} splits the envs into two halves (one per learning side), "
             f"expected an even number, got {c.num_envs}."),
            (0 <= self.selfplay.delta < 1, f"selfplay.delta: expected in [0, 1), got {self.selfplay.delta}."),
            (self.logging.checkpoint_every >= 1,
             f"logging.checkpoint_every: expected >= 1, got {self.logging.checkpoint_every}."),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)


def _ant_navigation() -> TaskConfig:
    return TaskConfig(name="ant_navigation")


def _humanoid_navigation() -> TaskConfig:
    # SPEC §7 and issue #10: attributes only (CompetEvo scaling, +-30% of the template),
    # rewards success 1000, forward 1.25, distance 1, control 0.1, contact 0.5e-6 (cap 10),
    # survive 5; root height bounds [1, 2]; the body starts standing on its rest pose.
    return TaskConfig(
        name="humanoid_navigation", structure_steps=0, attribute_steps=1,
        initial_morphology="humanoid", fixed_morphology="humanoid",
        attribute_mode="competevo", size_scale=0.3, gear_scale=0.3,
        distance_weight=1.0, ctrl_cost_weight=0.1, survive_reward=5.0, forward_reward_weight=1.25,
        contact_cost_weight=0.5e-6, contact_cost_max=10.0, healthy_z=(1.0, 2.0), start="rest_pose",
    )  # fmt: skip


def _ants_sumo() -> TaskConfig:
    # SPEC §7 and issue #10: 500 control steps, attributes only in CompetEvo's scaling form
    # (its sumo amplitudes: limbs within +-50%, gears within +-40% of the template), ring
    # radius U(2.5, 4.5); rewards win +2000, lose -2000, draw -1000, control 0.1, push 10,
    # move 10, survive 2; CompetEvo's dense-to-sparse annealing over 1000 iterations (its
    # configs' termination_epoch); hinge noise +-0.1 at the start (the env's default).
    return TaskConfig(
        name="ants_sumo", max_control_steps=500, structure_steps=0, attribute_steps=1,
        initial_morphology="ant", fixed_morphology="ant", attribute_mode="competevo",
        size_scale=0.5, gear_scale=0.4, ctrl_cost_weight=0.1, survive_reward=2.0,
        init_noise=0.1, dense_anneal_iterations=1000,
    )  # fmt: skip


#: Task group: registry name -> task defaults. ``ants_sumo`` trains with
#: ``examples/train_sumo.py`` (``examples/train.py task=ants_sumo`` hands over to it).
TASKS: dict[str, Callable[[], TaskConfig]] = {
    "ant_navigation": _ant_navigation,
    "humanoid_navigation": _humanoid_navigation,
    "ants_sumo": _ants_sumo,
}
#: Tasks whose reward has a contact-force term (``task.contact_cost_weight``).
CONTACT_TASKS: frozenset[str] = frozenset({"humanoid_navigation"})
#: Tasks without a structure stage (``task.structure_steps`` must be 0).
ATTRIBUTE_ONLY_TASKS: frozenset[str] = frozenset({"humanoid_navigation", "ants_sumo"})
#: Two-player tasks (``selfplay.*``; the env batch splits into one half per learning side).
TWO_PLAYER_TASKS: frozenset[str] = frozenset({"ants_sumo"})

#: Method name -> the method fields it sets (the ablation switches stay user-settable).
METHODS: dict[str, dict[str, Any]] = {
    "plain": {"name": "plain", "evolve": False, "frame": "none"},
    "equi": {"name": "equi", "evolve": False, "frame": "learned"},
    "evo": {"name": "evo", "evolve": True, "frame": "none"},
    "equievo": {"name": "equievo", "evolve": True, "frame": "learned"},
}

_TINY_WIDTHS = (8, 8)

#: Preset name -> dotted overrides applied on top of the task defaults.
#: ``paper`` and ``standard`` run the paper's 1000-step episodes; ``quick`` and ``tiny``
#: shorten them to fit their budgets and do not claim to reproduce the paper.
PRESETS: dict[str, dict[str, Any]] = {
    # Paper Table 2 (Ant: 500 iterations of 50,000 steps). 40 envs: T = 1250 >= 1000
    # control + 6 design steps, so every env completes a whole episode in each batch.
    "paper": {
        "collector.num_envs": 40,
        "collector.frames_per_batch": 50_000,
        "collector.iterations": 500,
        "ppo.minibatch_size": 2048,
        "ppo.epochs": 10,
        "task.max_control_steps": 1000,
    },
    # Between quick and paper: plain in at most 60 minutes on this project's 2-core machine
    # (shared, so timings vary ~2.5x with the load). Measured with this preset itself
    # (`method=plain preset=standard collector.iterations=2`): 9.0-12.6 s collect +
    # 17.6-18.8 s update = 27-31 s per iteration, so 45 iterations = 23 min. The slowest
    # rate seen (`method=plain preset=quick` under load 6: 1.26 ms per frame collect,
    # 0.82 ms per sample and epoch update) gives 16,384 x (1.26 + 4 x 0.82) ms = 74 s per
    # iteration, 45 x 74 s = 56 min: inside 60 either way. 737k frames (3% of the paper's
    # 25M). T = 16,384 / 16 = 1024 >= 1000 control + 6 design steps: each batch holds one
    # whole episode per env. EquiEvo's update costs ~5x plain's per sample today (quick:
    # ~4.6 ms per sample and epoch), so it needs the speed work to fit in 2 hours.
    "standard": {
        "collector.num_envs": 16,
        "collector.frames_per_batch": 16_384,
        "collector.iterations": 45,
        "ppo.minibatch_size": 2048,
        "ppo.epochs": 4,
        "ppo.lr_policy": 1e-4,
        "task.max_control_steps": 1000,
        "logging.checkpoint_every": 5,
        "logging.eval_episodes": 3,
    },
    # `make train` (EquiEvo) under 10 minutes on 2 CPU cores, venv install included.
    # Measured on a fresh clone (2026-12-16, after the packed networks): 6
    # iterations of this batch with 2 epochs took 96 s with the final evaluation, so the
    # preset now runs 15 iterations of 4 epochs (61,440 frames; see docs/results.md for
    # its measured wall time). Episodes of 200 control steps (T = 256 >= 200 + 6 design
    # steps): a smoke-sized run, not a reproduction.
    "quick": {
        "collector.num_envs": 16,
        "collector.frames_per_batch": 4096,
        "collector.iterations": 15,
        "ppo.minibatch_size": 512,
        "ppo.epochs": 4,
        "ppo.lr_policy": 1e-4,
        "task.max_control_steps": 200,
        "logging.checkpoint_every": 5,
        "logging.eval_episodes": 3,
    },
    # Smoke tests: a few hundred frames, two iterations, small networks.
    "tiny": {
        "collector.num_envs": 2,
        "collector.frames_per_batch": 64,
        "collector.iterations": 2,
        "ppo.minibatch_size": 32,
        "ppo.epochs": 1,
        "task.max_control_steps": 20,
        "task.max_nodes": 20,  # the humanoid has 18 nodes
        "network.structure_hidden": _TINY_WIDTHS,
        "network.attribute_hidden": _TINY_WIDTHS,
        "network.control_hidden": _TINY_WIDTHS,
        "network.vector_channels": (4, 4),
        "network.scalar_channels": _TINY_WIDTHS,
        "network.value_hidden": _TINY_WIDTHS,
        "network.value_mlp": (16,),
        "logging.checkpoint_every": 1,
        "logging.eval_episodes": 1,
        "logging.progress_bar": False,
    },
}

#: (task, preset) -> overrides applied after the preset: where a preset's episode length is
#: the navigation tasks' and the task's own differs (Ants Sumo: 500 control steps, SPEC §7).
TASK_PRESETS: dict[tuple[str, str], dict[str, Any]] = {
    ("ants_sumo", "paper"): {"task.max_control_steps": 500},
    ("ants_sumo", "standard"): {"task.max_control_steps": 500},
}

_GROUP_ALIASES = {"task.name": "task", "method.name": "method", "opponent_method": "selfplay.opponent_method"}


def _choose(registry: Mapping[str, Any], kind: str, name: str) -> str:
    if name not in registry:
        raise ConfigError(f"unknown {kind} {name!r}; choose one of {sorted(registry)}.")
    return name


def make_config(overrides: Sequence[str] = ()) -> Config:
    """Builds a validated :class:`Config` from ``key=value`` strings.

    Args:
        overrides: e.g. ``["task=ant_navigation", "method=evo", "preset=tiny",
            "ppo.lr_policy=1e-4", "method.frame=goal", "seed=3"]``. ``task``,
            ``method`` and ``preset`` select groups (in any position); other keys
            are field paths.

    Returns:
        The config.

    Raises:
        ConfigError: on an unknown task, method, preset or key, or a bad value; the
            message lists the valid choices.

    Examples:
        >>> cfg = make_config(["method=plain", "preset=tiny", "ppo.epochs=2"])
        >>> (cfg.method.evolve, cfg.ppo.epochs, cfg.collector.iterations)
        (False, 2, 2)
    """
    groups = {"task": "ant_navigation", "method": "equievo", "preset": "quick"}
    fields = []
    for key, text in parse_overrides(overrides):
        key = _GROUP_ALIASES.get(key, key)
        if key in groups:
            groups[key] = text.strip()
        else:
            fields.append((key, text))
    _choose(TASKS, "task", groups["task"])
    _choose(METHODS, "method", groups["method"])
    _choose(PRESETS, "preset", groups["preset"])

    config = Config(preset=groups["preset"], task=TASKS[groups["task"]]())
    for key, value in PRESETS[groups["preset"]].items():
        set_value(config, key, value)
    for key, value in TASK_PRESETS.get((groups["task"], groups["preset"]), {}).items():
        set_value(config, key, value)
    for name, value in METHODS[groups["method"]].items():
        set_value(config, f"method.{name}", value)
    for key, text in fields:
        set_from_text(config, key, text)
    config.validate()
    return config
