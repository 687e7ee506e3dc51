"""Property test: random design episodes always yield valid, compilable morphologies.

2,000 episodes (5 structure steps and 1 attribute step each) run through the stages'
inverse passes on one large batch, half with uniformly random choices (many invalid)
and half with choices drawn from the valid-choice mask, from two start bodies (the
atomic torso and the ant), with ``max_nodes`` small enough that the node limit is hit.
After every step the tree invariants are checked on the whole batch; at the end every
morphology is converted back and compiled by the scene builder.

``test_random_designs_start_control_standing_clear`` runs 500 random designs through
both stages of the real Ant Navigation env (the four-leg start and the atomic start,
each with its structure rules) and checks the control start of every body that
reaches control: above its lower height bound, clear of the floor, and alive after its
first control step with zero action.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import step_mdp

from equievo import keys
from equievo.envs.morphology import design_ops as D
from equievo.envs.morphology.presets import preset
from equievo.envs.morphology.tree import Morphology, depth_from_parent, stack_morphologies
from equievo.envs.scene.builder import compile_scene
from equievo.envs.stages.attribute import AttributeStage
from equievo.envs.stages.structure import StructureStage
from equievo.episode import Stage, stage_from_counters

EPISODES = 2000
N = 12
LIMITS = dict(max_depth=4, max_children=2, root_max_children=4)


def _check_tree(morphology: TensorDict, limits: D.StructureLimits) -> None:
    node_mask = morphology[D.NODE_MASK_KEY]
    parent = morphology[D.PARENT_KEY]
    depth = morphology[D.DEPTH_KEY]
    n_real = node_mask.sum(-1)
    rows = torch.arange(N)
    assert (n_real >= 1).all() and (n_real <= N).all()
    assert torch.equal(node_mask, rows < n_real[:, None]), "real nodes must come first"
    assert parent[:, 0].eq(-1).all() and parent[~node_mask].eq(-1).all()
    limb = node_mask & (rows > 0)
    assert ((parent >= 0) & (parent < rows))[limb].all(), "parents must precede children"
    torch.testing.assert_close(depth, depth_from_parent(parent, node_mask))
    assert (depth[node_mask] < limits.max_depth).all()
    children = D.child_counts(morphology)
    assert (children[:, 0] <= limits.root_max_children).all()
    assert (children[:, 1:] <= limits.max_children).all()
    mask = D.structure_mask(morphology, limits)
    removable = limb & (children == 0) & (depth >= limits.min_remove_depth)
    assert torch.equal(mask[..., 2], removable), "remove only for leaves at min_remove_depth or deeper"
    assert not mask[~node_mask][:, 1:].any(), "padding rows: only no-op"
    for key in (D.BONE_KEY, D.RADIUS_KEY, D.JOINT_AXIS_KEY, D.JOINT_RANGE_KEY, D.GEAR_KEY):
        assert torch.isfinite(morphology[key]).all(), key
    joints = morphology[D.JOINT_MASK_KEY]
    assert joints[limb].any(-1).all() and not joints[~limb].any()
    assert (morphology[D.BONE_KEY][limb].norm(dim=-1) > 0).all()
    assert (morphology[D.RADIUS_KEY][node_mask] > 0).all() and (morphology[D.GEAR_KEY][joints] > 0).all()
    ranges = morphology[D.JOINT_RANGE_KEY][joints]
    assert (ranges[:, 0] < ranges[:, 1]).all()


def _sample_structure(gen: torch.Generator, mask: torch.Tensor) -> torch.Tensor:
    uniform = torch.randint(0, 3, mask.shape[:-1], generator=gen)
    logits = torch.where(mask, 0.0, float("-inf"))
    masked = torch.distributions.Categorical(logits=logits).sample()
    half = torch.arange(mask.shape[0])[:, None] % 2 == 0
    return torch.where(half, uniform, masked)


def test_random_design_episodes_stay_valid():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    starts = [preset("atomic"), preset("ant_no_aux"), preset("four_leg")]
    initial = stack_morphologies([starts[(i % 4 == 3) + (i % 4 == 1) * 2] for i in range(EPISODES)], max_nodes=N)
    structure = StructureStage(5, masked=True, **LIMITS)  # samples from the valid choices (odd episodes)
    attribute = AttributeStage(1, edit_range=True)
    stages = Compose(structure, attribute)
    td = TensorDict({keys.MORPHOLOGY: initial}, batch_size=[EPISODES])
    td = stages._reset(td, td)
    assert td[keys.STAGE].eq(int(Stage.STRUCTURE)).all()
    grew = torch.zeros(EPISODES, dtype=torch.bool)
    for step in range(6):
        stage = td[keys.STAGE]
        td.set(keys.STRUCTURE_ACTION, _sample_structure(gen, td[keys.STRUCTURE_MASK]))
        action = torch.rand(EPISODES, N, attribute.action_dim, generator=gen) * 2 - 1
        action[::7] = action[::7].sign()  # saturating actions
        action[::11, 0, 0] = float("nan")
        td.set(keys.ATTRIBUTE_ACTION, action)
        edited = stages.inv(td)
        morphology = edited[keys.MORPHOLOGY]
        _check_tree(morphology, structure.limits)
        if step < 5:
            assert stage.eq(int(Stage.STRUCTURE)).all()
            grew |= morphology[D.NODE_MASK_KEY].sum(-1) > initial[D.NODE_MASK_KEY].sum(-1)
        else:
            assert stage.eq(int(Stage.ATTRIBUTE)).all()
            torch.testing.assert_close(morphology[D.PARENT_KEY], td[keys.MORPHOLOGY][D.PARENT_KEY])
        # what the task env does (docs/design.md §3): next stage from the counters
        nxt = edited.clone(False)
        nxt.set(keys.STAGE, stage_from_counters(edited[keys.STRUCTURE_STEPS_LEFT], edited[keys.ATTRIBUTE_STEPS_LEFT]))
        td = stages._step(edited, nxt)
        published = D.structure_mask(morphology, structure.limits) if structure.masked else D.every_choice(morphology)
        torch.testing.assert_close(td[keys.STRUCTURE_MASK], published)
    assert td[keys.STAGE].eq(int(Stage.CONTROL)).all()
    n_real = td[keys.MORPHOLOGY][D.NODE_MASK_KEY].sum(-1)
    assert grew.float().mean() > 0.5 and n_real.max() == N, "the random episodes should grow and hit max_nodes"
    assert td[keys.INVALID_ACTIONS][::2].gt(0).all() and td[keys.INVALID_ACTIONS][1::2].sum() < EPISODES
    for i in range(EPISODES):
        body = Morphology.from_tensordict(td[keys.MORPHOLOGY][i])
        model, _ = compile_scene([body], max_nodes=N)
        assert model.nu == body.num_hinges


def test_random_episodes_through_ant_navigation():
    """A smaller number of full episodes through the real task env and a collector."""
    from torchrl.collectors import Collector
    from torchrl.envs import TransformedEnv

    from equievo.envs.tasks.navigation.ant import AntNavigation

    batch, episode = 16, 5 + 1 + 3
    base = AntNavigation(
        batch_size=[batch], morphology="atomic", max_nodes=N, max_control_steps=3, seed=0, num_threads=1
    )
    env = TransformedEnv(base, Compose(StructureStage(5, **LIMITS), AttributeStage(1, edit_range=True)))
    env.set_seed(0)
    collector = Collector(
        env,
        None,
        frames_per_batch=batch * episode * 2,
        total_frames=batch * episode * 4,
        auto_register_policy_transforms=False,
    )
    limits = D.StructureLimits(**LIMITS)
    starts = 0
    for data in collector:
        nxt = data["next"]
        for key in (keys.NODE_SCALARS, keys.NODE_VECTORS, keys.NODE_POSITIONS, keys.GOAL, keys.REWARD):
            assert torch.isfinite(nxt[key]).all(), key
        _check_tree(nxt[keys.MORPHOLOGY].reshape(-1), limits)
        assert nxt[keys.END_REASON].ne(4).all(), "an evolved model failed to compile"
        starts += int((data[keys.STAGE].ne(int(Stage.CONTROL)) & nxt[keys.STAGE].eq(int(Stage.CONTROL))).sum())
    collector.shutdown()
    assert starts >= batch * 3


def _design_to_control(start: str, count: int, seed: int, **attribute_options):
    """Random structure (uniform over valid choices) and attribute (uniform in [-1, 1])
    actions for ``count`` bodies from ``start``; returns the env after the attribute step
    and the TensorDict of the first control step's input."""
    from equievo.envs.morphology.presets import START_STRUCTURE_RULES
    from equievo.envs.tasks.navigation.ant import AntNavigation

    gen = torch.Generator().manual_seed(seed)
    base = AntNavigation(batch_size=[count], morphology=start, max_nodes=N, seed=seed, num_threads=2)
    rules = dict(max_depth=4, max_children=2, **START_STRUCTURE_RULES[start])
    attribute = AttributeStage(1, bounds=D.AttributeBounds(**attribute_options))
    env = TransformedEnv(base, Compose(StructureStage(5, **rules), attribute))
    td = env.reset()
    for _ in range(6):
        mask = td[keys.STRUCTURE_MASK]
        logits = torch.where(mask, 0.0, float("-inf"))
        td.set(keys.STRUCTURE_ACTION, torch.distributions.Categorical(logits=logits).sample())
        td.set(keys.ATTRIBUTE_ACTION, torch.rand(count, N, attribute.action_dim, generator=gen) * 2 - 1)
        td.set(keys.ACTION, torch.zeros(count, N, 3))
        td = step_mdp(env.step(td))
    return env, base, td


def _start_heights(base) -> torch.Tensor:
    return torch.tensor(
        [float(d.qpos[i.root_qpos_adr + 2]) for d, i in zip(base._physics.datas, base._physics.indices, strict=True)],
        dtype=torch.float64,
    )


def test_random_designs_start_control_standing_clear():
    reached, margins, nodes = 0, [], []
    for start, seed in (("four_leg", 0), ("atomic", 1)):
        env, base, td = _design_to_control(start, 250, seed)
        control = td[keys.STAGE].eq(int(Stage.CONTROL))
        assert control.all(), "every design should reach control"
        reached += int(control.sum())
        height = _start_heights(base)
        rest = torch.tensor([i.rest_height for i in base._physics.indices])
        low = base.healthy_z[0]
        assert (height > low).all() and (height >= rest + base.start_lift - 1e-9).all()
        margins.append(float((height - low).min()))
        nodes.append(td[keys.NODE_MASK].sum(-1).float())
        if start == "four_leg":
            assert nodes[-1].min() >= 5, "the four-leg start keeps its legs"
        out = env.step(td.set(keys.ACTION, torch.zeros(250, N, 3)))
        assert not out["next", keys.DONE].any(), "a body ended on its first control step with zero action"
        env.close()
    assert reached == 500 and min(margins) > 0.4
    assert nodes[1].mean() > 2, "the atomic start grows"


def test_start_is_raised_above_rest_height_and_lower_bound():
    """3D bone edits (the option) make tall bodies: the start never puts one in the floor."""
    env, base, td = _design_to_control("atomic", 64, 2, bone=(-0.5, 0.5), bone_plane="xyz")
    height, low = _start_heights(base), base.healthy_z[0]
    rest = torch.tensor([i.rest_height for i in base._physics.indices], dtype=torch.float64)
    assert bool((rest > base.start_height).any()), "some design should be taller than the start height"
    torch.testing.assert_close(height, torch.clamp(rest + base.start_lift, min=base.start_height))
    assert (height > low).all()
    env.close()
