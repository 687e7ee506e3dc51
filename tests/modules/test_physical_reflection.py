"""A physically mirrored scene gets the mirrored action and the same value (docs/design.md "Reflections").

The scenes are real MuJoCo states: a body and its mirror image built by equievo's
builder (``equievo.testing.mirror``), observed by equievo's own observation code in
float64. With ``parity="physical"`` (the default) the control means, actions and
values agree to 1e-5 (in practice ~1e-15); the paper's formal treatment
(``parity="paper"``) fails the same check: the negative control.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from equievo import keys
from equievo.channels import NUM_SCALARS, NUM_VECTORS
from equievo.envs import compile_scene, preset
from equievo.envs.morphology.tree import Hinge, Morphology, Node
from equievo.modules import make_actor, make_critic
from equievo.testing import apply_og3, max_abs_difference, random_og3_element
from equievo.testing.mirror import mirror_state, mirrored_observations, scene_observation, vertical_mirror

N = 10
ATOL = 1e-5
FOUR_LEG_SWAP = torch.tensor([0, 4, 3, 2, 1])  # fl <-> fr, bl <-> br: the four-leg body's own mirror
DIMS = dict(num_scalars=NUM_SCALARS, num_vectors=NUM_VECTORS, max_nodes=N)


def grown_body() -> Morphology:
    """An asymmetric evolved body: uneven legs, a grown two-limb chain, 1-3 hinges per joint."""
    body = preset("four_leg")
    nodes = list(body.nodes)
    nodes[4] = Node(parent=0, bone=(0.35, -0.5, 0.1), radius=0.09, hinges=nodes[4].hinges)
    nodes.append(Node(2, (-0.3, 0.2, -0.25), 0.06, [Hinge((0.3, -0.8, 0.5), (-0.6, 0.5), 110.0)]))
    nodes.append(
        Node(
            5,
            (-0.2, 0.05, -0.3),
            0.05,
            [
                Hinge((0.9, 0.3, 0.1), (-0.4, 0.8), 70.0),
                Hinge((0.0, 0.4, 1.0), (-0.9, 0.3), 50.0),
                Hinge((0.2, 1.0, -0.3), (-0.3, 0.3), 35.0),
            ],
        )
    )
    two = [Hinge((1.0, 1.0, 0.2), (-0.5, 0.5), 90.0), Hinge((0.0, 0.0, 1.0), (-0.2, 0.7), 40.0)]
    nodes.append(Node(1, (0.25, 0.25, -0.2), 0.05, two))
    return Morphology(nodes)


def random_state(morphology: Morphology, seed: int):
    model, _ = compile_scene([morphology], max_nodes=N)
    rng = np.random.default_rng(seed)
    qpos = model.qpos0.copy()
    qpos[:3] = [rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(0.4, 0.8)]
    quat = rng.normal(size=4)
    qpos[3:7] = quat / np.linalg.norm(quat)
    qpos[7:] = rng.uniform(-0.5, 0.5, size=model.nq - 7)
    return qpos, rng.normal(size=model.nv), np.array([rng.uniform(-4, 4), rng.uniform(-4, 4), 0.0])


def pair(body: Morphology, seed: int, angle: float) -> tuple[TensorDict, TensorDict]:
    qpos, qvel, target = random_state(body, seed)
    return mirrored_observations(body, qpos, qvel, target, vertical_mirror(angle), N)


def four_leg_pair(seed: int, angle: float) -> tuple[TensorDict, TensorDict]:
    """The four-leg body and its mirrored state *in the same model* (legs swapped)."""
    body = preset("four_leg")
    qpos, qvel, target = random_state(body, seed)
    _, index = compile_scene([body], max_nodes=N)
    mirror = vertical_mirror(angle)
    qpos2, qvel2 = mirror_state(qpos, qvel, index[0], index[0], mirror, node_map=FOUR_LEG_SWAP.numpy())
    return scene_observation(body, qpos, qvel, target, N), scene_observation(body, qpos2, qvel2, mirror @ target, N)


def networks(parity="physical", frame=None, heading_channel=None, equi_actor=None, equi_critic=None, **actor_kwargs):
    """An EquiEvo actor and critic in float64 (the ablation switches as ``make_actor`` takes them)."""
    common = dict(method="equievo", frame=frame, heading_channel=heading_channel, parity=parity, **DIMS)
    torch.manual_seed(0)
    actor = make_actor(equi_actor=equi_actor, attribute_dim=0, **common, **actor_kwargs).double()
    critic = make_critic(equi_critic=equi_critic, **common).double()
    return actor, critic


def outputs(actor, critic, td: TensorDict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        out = critic(actor(td.clone()))
    return out.get(keys.LOC), out.get(keys.ACTION), out.get(keys.STATE_VALUE)


def mirror_gap(actor, critic, a: TensorDict, b: TensorDict, node_map: torch.Tensor | None = None):
    """(largest action-mean gap, value gap) between a scene and its mirror; node ``node_map[i]``
    of the mirror is the image of node ``i`` (hinge controls map to themselves)."""
    loc_a, act_a, v_a = outputs(actor, critic, a)
    loc_b, act_b, v_b = outputs(actor, critic, b)
    if node_map is not None:
        loc_b, act_b = loc_b[:, node_map], act_b[:, node_map]
        loc_a, act_a = loc_a[:, : len(node_map)], act_a[:, : len(node_map)]
    return max_abs_difference((loc_a, act_a), (loc_b, act_b)), float((v_a - v_b).abs().max())


FRAMES = {"equievo": dict(), "goal": dict(frame="goal"), "heading": dict(frame="heading", heading_channel=8)}


@pytest.mark.parametrize("variant", sorted(FRAMES))
@pytest.mark.parametrize("seed", [0, 1])
def test_grown_body_and_its_mirror(variant, seed):
    a, b = pair(grown_body(), seed, angle=0.7 + seed)
    actor, critic = networks(**FRAMES[variant])
    action_gap, value_gap = mirror_gap(actor, critic, a, b)
    assert action_gap <= ATOL and value_gap <= ATOL
    paper_actor, paper_critic = networks("paper", **FRAMES[variant])  # negative control
    paper_action, paper_value = mirror_gap(paper_actor, paper_critic, a, b)
    assert paper_action > 1e-3 and paper_value > 1e-5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_four_leg_mirrored_state_in_the_same_model(seed):
    """The issue's case: the same four-leg body, its state mirrored with the legs swapped."""
    a, b = four_leg_pair(seed, angle=-0.3 + seed)
    actor, critic = networks()
    action_gap, value_gap = mirror_gap(actor, critic, a, b, FOUR_LEG_SWAP)
    assert action_gap <= ATOL and value_gap <= ATOL
    paper_action, paper_value = mirror_gap(*networks("paper"), a, b, FOUR_LEG_SWAP)
    assert paper_action > 1e-3 and paper_value > 1e-5


def test_equi_actor_and_equi_critic_ablations():
    """EquiActor: the actor alone is mirror-equivariant; EquiCritic: the critic alone."""
    a, b = pair(grown_body(), 3, angle=2.0)
    equi_actor, plain_critic = networks(equi_critic=False)
    loc_a, _, v_a = outputs(equi_actor, plain_critic, a)
    loc_b, _, v_b = outputs(equi_actor, plain_critic, b)
    assert max_abs_difference(loc_a, loc_b) <= ATOL and float((v_a - v_b).abs().max()) > 1e-5
    plain_actor, equi_critic = networks(equi_actor=False)
    loc_a, _, v_a = outputs(plain_actor, equi_critic, a)
    loc_b, _, v_b = outputs(plain_actor, equi_critic, b)
    assert float((v_a - v_b).abs().max()) <= ATOL and max_abs_difference(loc_a, loc_b) > 1e-3


def test_jsmlp_and_padded_reference():
    a, b = pair(grown_body(), 4, angle=-1.2)
    for kwargs in (dict(jsmlp=True), dict(packed=False)):
        actor, critic = networks(**kwargs)
        action_gap, value_gap = mirror_gap(actor, critic, a, b)
        assert action_gap <= ATOL and value_gap <= ATOL, kwargs


def test_batched_scenes_and_mirrors_together():
    """Scenes and mirrors in one batch (with padding rows of different lengths) agree pairwise."""
    a1, b1 = pair(grown_body(), 5, angle=0.4)
    a2, b2 = four_leg_pair(6, angle=1.9)
    batch = torch.cat([a1, a2, b1, b2])
    actor, critic = networks()
    loc, _, value = outputs(actor, critic, batch)
    assert max_abs_difference(loc[0], loc[2]) <= ATOL and max_abs_difference(loc[1][:5], loc[3][FOUR_LEG_SWAP]) <= ATOL
    assert float((value[:2] - value[2:]).abs().max()) <= ATOL


def test_normalizer_keeps_pseudoscalars_odd():
    """With running statistics (a non-zero mean of the bone's y component) the physical
    treatment still holds; a normaliser that centres the pseudoscalar breaks it."""
    body = grown_body()
    stats = torch.cat([pair(body, s, angle=0.1 * s)[0] for s in range(6)])
    assert abs(float(stats.get(keys.NODE_SCALARS)[..., 11][stats.get(keys.NODE_MASK)].mean())) > 1e-2
    a, b = pair(body, 7, angle=0.9)
    actor, critic = networks()
    actor.update_normalizer(stats)
    critic.update_normalizer(stats)
    action_gap, value_gap = mirror_gap(actor, critic, a, b)
    assert action_gap <= ATOL and value_gap <= ATOL
    for module in (actor, critic):  # negative control: centre every scalar
        module.normalizer.odd_scalars.zero_()
    action_gap, value_gap = mirror_gap(actor, critic, a, b)
    assert action_gap > 1e-4 or value_gap > 1e-5


def test_rotations_stay_exact_and_the_formal_reflection_is_no_longer_a_symmetry():
    a, _ = pair(grown_body(), 8, angle=0.0)
    actor, critic = networks()
    vector_keys = {keys.NODE_VECTORS: -2, keys.NODE_POSITIONS: -1, keys.GOAL: -1}
    rot, _ = random_og3_element(torch.Generator().manual_seed(1), torch.float64, reflect=False)
    rotated = apply_og3(a, rot, vector_keys=vector_keys)
    assert max_abs_difference(outputs(actor, critic, a), outputs(actor, critic, rotated)) <= 1e-10
    ref, _ = random_og3_element(torch.Generator().manual_seed(2), torch.float64, reflect=True)
    assert torch.linalg.det(ref) < 0
    formal = apply_og3(a, ref, vector_keys=vector_keys)  # every channel by R, pseudovectors too
    assert max_abs_difference(outputs(actor, critic, a), outputs(actor, critic, formal)) > 1e-3
    paper = networks("paper")
    assert max_abs_difference(outputs(*paper, a), outputs(*paper, formal)) <= 1e-10


def test_parity_option_is_checked():
    with pytest.raises(ValueError, match="parity"):
        make_actor(method="equievo", parity="formal", attribute_dim=0, **DIMS)
    with pytest.raises(ValueError, match="vector_parity: expected 9 entries"):
        make_critic(method="equievo", parity="physical", vector_parity=(1, -1), **DIMS)
    paper_actor = make_actor(method="equievo", parity="paper", attribute_dim=0, **DIMS)
    assert paper_actor.pseudo is None and paper_actor.frame.pseudo is None
    actor = make_actor(method="equievo", attribute_dim=0, **DIMS)
    assert actor.pseudo is not None and actor.frame.pseudo is not None
    # the LRF reads the 5 true vector channels (of 9) and 25 true scalars (of 26)
    assert (actor.frame.gnn.embed.in_vectors, paper_actor.frame.gnn.embed.in_vectors) == (5, 9)
