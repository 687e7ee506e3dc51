"""The ``task`` section of the config: the environment, its reward and its design stages."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from types import MappingProxyType

from equievo.configs.fields import ConfigError, check_section, setting
from equievo.envs.morphology.presets import START_STRUCTURE_RULES

#: The task registry's names (``task=<name>``; the group options in ``equievo.configs.groups``).
TASK_NAMES: tuple[str, ...] = ("ant_navigation", "humanoid_navigation", "ants_sumo")
#: Tasks whose reward has a contact-force term (``task.contact_cost_weight``).
CONTACT_TASKS: frozenset[str] = frozenset({"humanoid_navigation"})
#: Tasks without a structure stage (``task.structure_steps`` must be 0).
ATTRIBUTE_ONLY_TASKS: frozenset[str] = frozenset({"humanoid_navigation", "ants_sumo"})
#: Two-player tasks (``selfplay.*``; the env batch splits into one half per learning side).
TWO_PLAYER_TASKS: frozenset[str] = frozenset({"ants_sumo"})

#: Named control starts (docs/design.md §3): root height, its noise and the joint noise.
#: ``paper_code``: the paper's code registers the root at z = 0.75 and does not reset the
#: body after the design steps (no joint noise); ``transform2act``: z = 0.4 +- 0.1 and
#: +-0.1 uniform noise on joint positions and velocities.
STARTS: Mapping[str, Mapping[str, float]] = MappingProxyType({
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
})

#: Task -> the attribute Gaussian's initial log standard deviation when
#: ``network.attribute_log_std`` is ``None``. Ant Navigation: -2.3 (sigma 0.1, both reference
#: codebases). Humanoid Navigation and Ants Sumo: the paper's code's DevPolicy samples the
#: scales from ``N(mean, exp(scale_log_std) / 5)`` with ``scale_log_std: 0``
#: (``custom/models/dev_actor.py``): sigma 0.2, log 0.2 = -1.609.
TASK_ATTRIBUTE_LOG_STD: Mapping[str, float] = MappingProxyType({
    "ant_navigation": -2.3,
    "humanoid_navigation": math.log(0.2),
    "ants_sumo": math.log(0.2),
})

#: Settings only Humanoid Navigation's env takes, with the value every other task must keep.
HUMANOID_ONLY: Mapping[str, object] = MappingProxyType({
    "time_base": "control", "ctrl_range": None, "joint_damping": 1.0, "joint_armature": 1.0, "frozen_nodes": (),
})


@dataclasses.dataclass
class TaskConfig:
    """The environment and its reward (paper §4.1, App. E.1); a task's registry entry sets defaults.

    Attributes:
        name: the task's registry name (``task=<name>`` selects the group; see
            :data:`TASK_NAMES`).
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
        frozen_nodes: Humanoid Navigation: indices of the nodes the attribute stage never
            edits (the paper's code leaves the gym humanoid's arms unscaled: the task's
            default lists ``gym_humanoid``'s four arm nodes).
        time_base: Humanoid Navigation: what the forward and distance terms divide a
            step's displacement by: ``timestep`` (the paper's code: the physics
            timestep) or ``control`` (the control step; every other task).
        ctrl_range: Humanoid Navigation: motor ``ctrlrange`` half-width (the code: 0.4),
            ``None`` for none.
        joint_damping: Humanoid Navigation: damping of every hinge (``gym_humanoid``: 5).
        joint_armature: Humanoid Navigation: armature of every hinge (``gym_humanoid``: 0.01).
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
    frozen_nodes: tuple[int, ...] = setting((), ge=0)
    time_base: str = setting("control", choices=("timestep", "control"))
    ctrl_range: float | None = setting(None, gt=0)
    joint_damping: float = setting(1.0, ge=0)
    joint_armature: float = setting(1.0, ge=0)
    initial_morphology: str = setting("four_leg")
    fixed_morphology: str = setting("ant")
    goal_distance: tuple[float, ...] = setting((3.0, 4.0), ge=0, length=2, order="<=")
    goal_radius: float = setting(0.5, gt=0)
    success_reward: float = setting(1000.0)
    distance_weight: float = setting(10.0)
    ctrl_cost_weight: float = setting(0.01, ge=0)
    survive_reward: float = setting(1.0)
    forward_reward_weight: float = setting(0.0)
    healthy_z: tuple[float, ...] = setting((0.28, 0.8), length=2, order="<")
    contact_cost_weight: float = setting(0.0, ge=0)
    contact_cost_max: float = setting(10.0, ge=0)
    start: str = setting("paper_code", choices=tuple(STARTS))
    start_height: float | None = setting(None, ge=0)
    start_height_noise: float | None = setting(None, ge=0)
    init_noise: float | None = setting(None, ge=0)
    arena_radius: tuple[float, ...] = setting((2.5, 4.5), gt=0, length=2, order="<=")
    win_reward: float = setting(2000.0, ge=0)
    lose_penalty: float = setting(2000.0, ge=0)
    draw_penalty: float = setting(1000.0, ge=0)
    push_weight: float = setting(10.0, ge=0)
    move_weight: float = setting(10.0, ge=0)
    dense_anneal_iterations: int = setting(0, ge=0)

    def __post_init__(self) -> None:
        check_section(self, "task")
        checks = [
            (self.contact_cost_weight == 0 or self.name in CONTACT_TASKS,
             f"task.contact_cost_weight: only {sorted(CONTACT_TASKS)} have a contact term, "
             f"expected 0 for task {self.name!r}, got {self.contact_cost_weight}."),
            (self.structure_steps == 0 or self.name not in ATTRIBUTE_ONLY_TASKS,
             f"task.structure_steps: task {self.name!r} evolves attributes only, expected 0, "
             f"got {self.structure_steps}."),
        ]  # fmt: skip
        if self.name != "humanoid_navigation":
            for field, default in HUMANOID_ONLY.items():
                value = getattr(self, field)
                checks.append((
                    (tuple(value) if isinstance(value, (list, tuple)) else value) == default,
                    f"task.{field}: only 'humanoid_navigation' takes it, expected {default!r} for task "
                    f"{self.name!r}, got {value!r}.",
                ))  # fmt: skip
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)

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
