"""The ``task`` section of the config: one dataclass per task family.

:class:`TaskConfig` holds what every task has (episode, physics, design stages, control
start, the control and survive terms); :class:`NavigationConfig` (Ant Navigation) adds the
goals and the navigation reward, :class:`HumanoidNavigationConfig` the humanoid's contact
term and body settings, :class:`AntsSumoConfig` the arena and the match rewards.
``task=<name>`` picks the class (:data:`TASK_CONFIGS`), so a field a task does not have is
an unknown key for it (:func:`check_task_fields` names the task and the fields it takes).
The fields a task's env constructor takes carry the constructor's argument names
(:attr:`TaskConfig.ENV_FIELDS`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from types import MappingProxyType
from typing import Any, ClassVar

from equievo.configs.fields import ConfigError, check_section, setting
from equievo.envs.morphology.presets import START_STRUCTURE_RULES

#: The task registry's names (``task=<name>``; the group options in ``equievo.configs.groups``).
TASK_NAMES: tuple[str, ...] = ("ant_navigation", "humanoid_navigation", "ants_sumo")
#: Tasks without a structure stage (``task.structure_steps`` must be 0).
ATTRIBUTE_ONLY_TASKS: frozenset[str] = frozenset({"humanoid_navigation", "ants_sumo"})
#: Two-player tasks (``selfplay.*``; the env batch splits into one half per learning side).
TWO_PLAYER_TASKS: frozenset[str] = frozenset({"ants_sumo"})

#: Named control starts (docs/design.md §3): root height, its noise and the joint noise.
#: ``paper_code``: the paper's code registers the root at z = 0.75 and does not reset the
#: body after the design steps (no joint noise); ``transform2act``: z = 0.4 +- 0.1 and
#: +-0.1 uniform noise on joint positions and velocities.
STARTS: Mapping[str, Mapping[str, float]] = MappingProxyType(
    {
        "paper_code": MappingProxyType({"start_height": 0.75, "start_height_noise": 0.0, "init_noise": 0.0}),
        "transform2act": MappingProxyType({"start_height": 0.4, "start_height_noise": 0.1, "init_noise": 0.1}),
        # Humanoid Navigation: the body standing on its rest pose (raised by the env's
        # start_lift clearance), +-0.01 joint noise as gymnasium's humanoid reset.
        "rest_pose": MappingProxyType({"start_height": 0.0, "start_height_noise": 0.0, "init_noise": 0.01}),
        # Humanoid Navigation as the paper's code: the gym humanoid's torso registered at z 1.4
        # (0.107 m above its rest height, so it drops onto its feet), no joint noise (the model
        # rebuilt after the design step starts at qpos0).
        "paper_code_humanoid": MappingProxyType({"start_height": 1.4, "start_height_noise": 0.0, "init_noise": 0.0}),
        # Ants Sumo as the paper's code: torsos registered at z 1.5 (1 m above the arena top),
        # +-0.1 hinge noise (CompetEvo's reset).
        "paper_code_sumo": MappingProxyType({"start_height": 1.5, "start_height_noise": 0.0, "init_noise": 0.1}),
    }
)

#: Task -> the attribute Gaussian's initial log standard deviation when
#: ``network.attribute_log_std`` is ``None``. Ant Navigation: -2.3 (sigma 0.1, both reference
#: codebases). Humanoid Navigation and Ants Sumo: the paper's code's DevPolicy samples the
#: scales from ``N(mean, exp(scale_log_std) / 5)`` with ``scale_log_std: 0``
#: (``custom/models/dev_actor.py``): sigma 0.2, log 0.2 = -1.609.
TASK_ATTRIBUTE_LOG_STD: Mapping[str, float] = MappingProxyType(
    {
        "ant_navigation": -2.3,
        "humanoid_navigation": math.log(0.2),
        "ants_sumo": math.log(0.2),
    }
)


@dataclasses.dataclass
class TaskConfig:
    """What every task has: the episode, the physics, the design stages and the control start
    (docs/design.md); a task's group (:data:`TASK_CONFIGS`) adds its own fields.

    Attributes:
        name: the task's registry name (``task=<name>`` selects the group and its class;
            see :data:`TASK_NAMES`).
        max_nodes: padded node count ``N`` of every graph.
        max_control_steps: control steps per episode (1000 for navigation).
        timestep: physics timestep in seconds.
        frame_skip: physics steps per control step.
        friction_cone: MuJoCo's friction cone: ``pyramidal`` (MuJoCo's default, the
            paper's code) or ``elliptic`` (the physics exactly symmetric under rotations
            about the vertical and mirror images; docs/design.md).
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
        freeze_first_child: the paper's code's first-child rule (the first child of each
            leg grows nothing and is never edited; at most 21 nodes); ``None``: the rule
            of ``initial_morphology`` (on for ``four_leg``, off for ``atomic``).
        mask_structure_choices: ``False`` (the paper's code): the structure head samples
            no-op, add and remove from an unmasked categorical, an invalid choice is a
            no-op; ``True``: invalid choices are masked out (equievo before issue 18).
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
        gear_scale: ``competevo`` mode: gears scale by ``1 + gear_scale * s``
            (Humanoid Navigation: 0.15, the paper's code's ``1 + 0.5 * 0.3 s``).
        initial_morphology: morphology preset design stages start from: ``four_leg``
            (the paper's code) or ``atomic`` (the torso alone, the paper's text).
        fixed_morphology: morphology preset used by methods that do not evolve.
        ctrl_cost_weight: weight of the squared-action cost.
        survive_reward: reward per control step alive.
        start: the named control start (:data:`STARTS`) that fills the three fields
            below where they are ``None``.
        start_height: root height at the start of control (m, absolute); a body is
            always raised to clear both its rest height and the task's ``healthy_z[0]``.
        start_height_noise: half-width of the uniform noise on ``start_height``
            (navigation tasks).
        init_noise: half-width of the uniform noise on the initial joint state.
    """

    #: The fields the task's env constructor takes, under the same names (the start
    #: fields resolved by :meth:`start_state`); a subclass extends it.
    ENV_FIELDS: ClassVar[tuple[str, ...]] = (
        "max_nodes",
        "timestep",
        "frame_skip",
        "friction_cone",
        "max_control_steps",
        "start_height",
        "init_noise",
    )

    name: str = setting("ant_navigation", choices=TASK_NAMES)
    max_nodes: int = setting(32, ge=1)
    max_control_steps: int = setting(1000, ge=1)
    timestep: float = setting(0.003, gt=0)
    frame_skip: int = setting(5, ge=1)
    friction_cone: str = setting("pyramidal", choices=("pyramidal", "elliptic"))
    structure_steps: int = setting(5, ge=0)
    attribute_steps: int = setting(1, ge=0)
    max_depth: int = setting(4, ge=1)
    max_children: int = setting(2, ge=0)
    root_max_children: int | None = setting(None, ge=0)
    min_remove_depth: int | None = setting(None, ge=1)
    freeze_first_child: bool | None = setting(None)
    mask_structure_choices: bool = setting(False)
    hip_hinges: str = setting("pitch", choices=("pitch", "yaw_pitch"))
    bone_plane: str = setting("xy", choices=("xy", "xyz"))
    bone_bound: tuple[float, ...] = setting((-0.4, 0.4), length=2, order="<")
    radius_bounds: tuple[float, ...] = setting((0.03, 0.10), gt=0, length=2, order="<")
    gear_bounds: tuple[float, ...] = setting((20.0, 400.0), gt=0, length=2, order="<")
    attribute_mode: str = setting("transform2act", choices=("transform2act", "competevo"))
    size_scale: float = setting(0.5, ge=0, lt=1)
    gear_scale: float = setting(0.4, ge=0, lt=1)
    initial_morphology: str = setting("four_leg")
    fixed_morphology: str = setting("ant")
    ctrl_cost_weight: float = setting(0.01, ge=0)
    survive_reward: float = setting(1.0)
    start: str = setting("paper_code", choices=tuple(STARTS))
    start_height: float | None = setting(None, ge=0)
    start_height_noise: float | None = setting(None, ge=0)
    init_noise: float | None = setting(None, ge=0)

    def __post_init__(self) -> None:
        check_section(self, "task")
        expected = TASK_CONFIGS.get(self.name)
        if expected is not type(self):
            raise ConfigError(f"task.name: task {self.name!r} takes {expected.__name__}, got {type(self).__name__}.")
        if self.structure_steps != 0 and self.name in ATTRIBUTE_ONLY_TASKS:
            raise ConfigError(
                f"task.structure_steps: task {self.name!r} evolves attributes only, expected 0, "
                f"got {self.structure_steps}."
            )

    def structure_rules(self) -> dict[str, int]:
        """The structure stage's limits: explicit fields win, ``None`` takes the start's rule."""
        rules = START_STRUCTURE_RULES.get(
            self.initial_morphology, {"root_max_children": 4, "min_remove_depth": 1, "freeze_first_child": False}
        )
        out = {"max_depth": self.max_depth, "max_children": self.max_children}
        for name in ("root_max_children", "min_remove_depth", "freeze_first_child"):
            value = getattr(self, name)
            out[name] = rules[name] if value is None else value
        return out

    def start_state(self) -> dict[str, float]:
        """``start_height``, ``start_height_noise`` and ``init_noise``: explicit fields win over ``start``."""
        named = STARTS[self.start]
        return {name: named[name] if getattr(self, name) is None else getattr(self, name) for name in named}

    def env_arguments(self) -> dict[str, Any]:
        """The env constructor's arguments this section sets (:attr:`ENV_FIELDS`, by name).

        The start fields are :meth:`start_state`'s; tuples stay tuples.
        """
        start = self.start_state()
        return {name: start[name] if name in start else getattr(self, name) for name in self.ENV_FIELDS}


@dataclasses.dataclass
class NavigationConfig(TaskConfig):
    """Ant Navigation (and the base of Humanoid Navigation): goals and the navigation reward.

    Attributes:
        goal_distance: ``(low, high)`` of the uniform goal distance.
        goal_radius: distance at which a goal counts as reached.
        success_reward: reward for reaching a goal.
        distance_weight: weight of the decrease in goal distance per second.
        forward_reward_weight: weight of ``heading . velocity`` (0 disables; the
            paper's forward-reward ablation uses 5).
        healthy_z: ``(low, high)`` torso height bounds; leaving them terminates.
    """

    ENV_FIELDS: ClassVar[tuple[str, ...]] = (
        *TaskConfig.ENV_FIELDS,
        "start_height_noise",
        "goal_distance",
        "goal_radius",
        "success_reward",
        "distance_weight",
        "ctrl_cost_weight",
        "survive_reward",
        "forward_reward_weight",
        "healthy_z",
    )

    goal_distance: tuple[float, ...] = setting((3.0, 4.0), ge=0, length=2, order="<=")
    goal_radius: float = setting(0.5, gt=0)
    success_reward: float = setting(1000.0)
    distance_weight: float = setting(10.0)
    forward_reward_weight: float = setting(0.0)
    healthy_z: tuple[float, ...] = setting((0.28, 0.8), length=2, order="<")


@dataclasses.dataclass
class HumanoidNavigationConfig(NavigationConfig):
    """Humanoid Navigation: the navigation fields, the contact term and the body settings.

    The field defaults are the neutral values older checkpoints ran with (no contact term,
    the control step as time base, no ctrl range); the ``humanoid_navigation`` group
    (``equievo.configs.groups``) sets the paper's code's values.

    Attributes:
        contact_cost_weight: weight of the summed squared external contact forces (the
            paper's code: 0.5e-6).
        contact_cost_max: cap of the contact cost.
        time_base: what the forward and distance terms divide a step's displacement by:
            ``timestep`` (the paper's code: the physics timestep) or ``control`` (the
            control step, as the other tasks).
        ctrl_range: motor ``ctrlrange`` half-width (the code: 0.4), ``None`` for none.
        joint_damping: damping of every hinge (``gym_humanoid``: 5).
        joint_armature: armature of every hinge (``gym_humanoid``: 0.01).
        frozen_nodes: indices of the nodes the attribute stage never edits (the paper's
            code leaves the gym humanoid's arms unscaled: ``gym_humanoid``'s four arm nodes).
    """

    ENV_FIELDS: ClassVar[tuple[str, ...]] = (
        *NavigationConfig.ENV_FIELDS,
        "contact_cost_weight",
        "contact_cost_max",
        "time_base",
        "ctrl_range",
        "joint_damping",
        "joint_armature",
    )

    name: str = setting("humanoid_navigation", choices=TASK_NAMES)
    contact_cost_weight: float = setting(0.0, ge=0)
    contact_cost_max: float = setting(10.0, ge=0)
    time_base: str = setting("control", choices=("timestep", "control"))
    ctrl_range: float | None = setting(None, gt=0)
    joint_damping: float = setting(1.0, ge=0)
    joint_armature: float = setting(1.0, ge=0)
    frozen_nodes: tuple[int, ...] = setting((), ge=0)


@dataclasses.dataclass
class AntsSumoConfig(TaskConfig):
    """Ants Sumo: the ring and the match rewards (the control and survive terms are the
    common ``ctrl_cost_weight`` and ``survive_reward``).

    Attributes:
        arena_radius: ``(low, high)`` of the ring radius drawn per episode (m).
        win_reward: paid to the winner.
        lose_penalty: subtracted from the loser.
        draw_penalty: subtracted from both agents on a draw or time limit.
        push_weight: weight of ``-exp(-|p_opp|)``.
        move_weight: weight of the velocity towards the opponent.
        dense_anneal_iterations: CompetEvo's dense-to-sparse annealing: the reward of
            iteration ``i`` (from 1) is ``alpha * dense + (1 - alpha) * sparse`` with
            ``alpha = max(1 - (i - 1) / dense_anneal_iterations, 0)``; 0 disables it (the
            plain sum of every term).
    """

    ENV_FIELDS: ClassVar[tuple[str, ...]] = (*TaskConfig.ENV_FIELDS, "arena_radius")
    #: The fields of the env's ``SumoRewardWeights``, under the same names.
    REWARD_FIELDS: ClassVar[tuple[str, ...]] = (
        "win_reward",
        "lose_penalty",
        "draw_penalty",
        "ctrl_cost_weight",
        "push_weight",
        "move_weight",
        "survive_reward",
    )

    name: str = setting("ants_sumo", choices=TASK_NAMES)
    arena_radius: tuple[float, ...] = setting((2.5, 4.5), gt=0, length=2, order="<=")
    win_reward: float = setting(2000.0, ge=0)
    lose_penalty: float = setting(2000.0, ge=0)
    draw_penalty: float = setting(1000.0, ge=0)
    push_weight: float = setting(10.0, ge=0)
    move_weight: float = setting(10.0, ge=0)
    dense_anneal_iterations: int = setting(0, ge=0)

    def reward_weights(self) -> dict[str, float]:
        """The env's reward weights (``SumoRewardWeights``' fields, by name)."""
        return {name: getattr(self, name) for name in self.REWARD_FIELDS}


#: Task name -> its config class (``task=<name>`` picks it).
TASK_CONFIGS: Mapping[str, type[TaskConfig]] = MappingProxyType(
    {
        "ant_navigation": NavigationConfig,
        "humanoid_navigation": HumanoidNavigationConfig,
        "ants_sumo": AntsSumoConfig,
    }
)


def task_fields(name: str) -> tuple[str, ...]:
    """The fields task ``name`` takes, in their order.

    Raises:
        ConfigError: naming ``task.name`` when no task of that name exists.
    """
    if name not in TASK_CONFIGS:
        raise ConfigError(f"task.name: expected one of {list(TASK_CONFIGS)}, got {name!r}.")
    return tuple(f.name for f in dataclasses.fields(TASK_CONFIGS[name]))


def check_task_fields(name: str, fields: Iterable[str]) -> None:
    """Refuses a ``task.<field>`` that task ``name`` does not have.

    Raises:
        ConfigError: naming the field, the task and the fields it takes.
    """
    known = task_fields(name)
    for field in fields:
        if field not in known:
            owners = [task for task in TASK_CONFIGS if field in task_fields(task)]
            where = f" (a field of {owners})" if owners else ""
            raise ConfigError(f"task.{field}: task {name!r} has no such field{where}; it takes {list(known)}.")
