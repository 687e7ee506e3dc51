"""play_matches and AgentPolicies: win / lose / draw rates between two policies on AntsSumo."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, Transform, TransformedEnv

from equievo import keys
from equievo.envs.stages.sumo_attribute import SumoAttributeStage
from equievo.envs.tasks.sumo.env import AntsSumo
from equievo.envs.tasks.sumo.outcome import Outcome
from equievo.episode import Stage
from equievo.matches import AgentPolicies, match_step_limit, play_matches, record_match
from equievo.modules import make_actor

N = 16


class Still(TensorDictModuleBase):
    """A trivial policy: zero torque on every hinge, and no design change."""

    in_keys = [keys.NODE_MASK]
    out_keys = [keys.ACTION, keys.ATTRIBUTE_ACTION]

    def forward(self, td):
        mask = td.get(keys.NODE_MASK)
        td.set(keys.ACTION, torch.zeros(*mask.shape, 3))
        td.set(keys.ATTRIBUTE_ACTION, torch.zeros(*mask.shape, 5))
        return td


def _env(pair, b=2, **kwargs):
    return AntsSumo(batch_size=[b], morphology=pair, seed=0, max_nodes=N, num_threads=2, **kwargs)


@pytest.mark.parametrize(
    "pair,expected",
    [
        # a torso alone rests at 0.25 m on the arena, below the 0.29 m limit: it is out at once
        (("ant", "atomic"), "win_rate"),
        (("atomic", "ant"), "lose_rate"),
        (("atomic", "atomic"), "draw_rate"),  # both out in the same step: a draw
    ],
)
def test_decided_matches(pair, expected):
    env = _env(pair)
    result = play_matches(env, Still(), Still(), episodes=3)
    assert result["episodes"] == 3 and result[expected] == 1.0
    assert result["win_rate"] + result["lose_rate"] + result["draw_rate"] == pytest.approx(1.0)
    assert result["lengths"] == [1, 1, 1]
    assert all(2.5 <= r <= 4.5 for r in result["radii"])
    env.close()


def test_standing_still_until_the_time_limit_is_a_draw():
    env = _env("ant", b=3, max_control_steps=6)
    result = play_matches(env, Still(), Still(), episodes=5)  # two rounds of 3
    assert result["episodes"] == 5 and result["draw_rate"] == 1.0 and result["lengths"] == [6] * 5
    env.close()


def test_learned_policies_with_the_design_stage():
    env = TransformedEnv(_env("ant", max_control_steps=10), SumoAttributeStage())
    torch.manual_seed(0)
    dims = env.base_env.graph_dims()
    a = make_actor(method="equievo", attribute_dim=5, **dims)
    b = make_actor(method="plain", attribute_dim=5, **dims)
    result = play_matches(env, a, b)
    assert result["episodes"] == 2
    assert result["win_rate"] + result["lose_rate"] + result["draw_rate"] == pytest.approx(1.0)
    assert all(1 <= n <= 10 for n in result["lengths"])
    env.close()


def test_agent_policies_checks_the_agent_count():
    env = _env("ant")
    td = env.reset()
    with pytest.raises(ValueError, match="2 agents"):
        AgentPolicies([Still(), Still(), Still()])(td)
    out = AgentPolicies([Still(), Still()])(td)
    assert out[keys.AGENT_ACTION].shape == (2, 2, N, 3)
    env.close()


def test_record_match_renders_the_arena_until_the_end():
    env = TransformedEnv(_env(("ant", "atomic")), SumoAttributeStage())
    frames, result = record_match(env, Still(), Still(), width=96, height=72)
    assert result == {"outcome": int(Outcome.WIN), "length": 1}
    assert len(frames) == 2 and frames[0].shape == (72, 96, 3) and frames[0].dtype.name == "uint8"
    assert frames[0].std() > 1.0  # not a blank image
    with pytest.raises(ValueError, match="index"):
        env.base_env.render(5)
    td = env.reset()
    td.set(keys.AGENT_ACTION, torch.zeros(2, 2, N, 3))
    with pytest.raises(KeyError, match=r"attribute_action.*missing from the step input"):
        env.step(td)
    env.close()


class StructureCountdown(Transform):
    """A stand-in structure stage: ``n`` per-agent structure steps that leave the body unchanged."""

    def __init__(self, n):
        super().__init__(in_keys=[], out_keys=[])
        self.n = n

    def _reset(self, tensordict, tensordict_reset):
        left = torch.full_like(tensordict_reset.get(keys.AGENT_STRUCTURE_STEPS_LEFT), self.n)
        tensordict_reset.set(keys.AGENT_STRUCTURE_STEPS_LEFT, left)
        return tensordict_reset

    def _inv_call(self, tensordict):
        left = tensordict.get(keys.AGENT_STRUCTURE_STEPS_LEFT)
        tensordict.set(keys.AGENT_STRUCTURE_STEPS_LEFT, (left - 1).clamp_min(0))
        return tensordict


def test_match_step_limit_counts_both_design_counters():
    td = TensorDict(
        {
            keys.AGENT_STRUCTURE_STEPS_LEFT: torch.tensor([[3, 1], [0, 0]]),
            keys.AGENT_ATTRIBUTE_STEPS_LEFT: torch.tensor([[1, 1], [2, 0]]),
        },
        batch_size=[2, 2],
    )
    assert match_step_limit(td, 10) == 3 + 2 + 10 + 1


def test_record_match_and_play_matches_wait_out_the_structure_steps():
    # 3 structure + 1 attribute design steps, then 4 control steps standing still: a draw
    env = TransformedEnv(_env("ant", max_control_steps=4), Compose(StructureCountdown(3), SumoAttributeStage()))
    td = env.reset()
    assert td[keys.AGENT_STAGE].eq(int(Stage.STRUCTURE)).all()
    assert match_step_limit(td, 4) == 3 + 1 + 4 + 1
    frames, result = record_match(env, Still(), Still(), width=32, height=24, every=1)
    assert result == {"outcome": int(Outcome.DRAW), "length": 4}  # the old limit (6) stopped at 2, RUNNING
    assert len(frames) == 5
    played = play_matches(env, Still(), Still(), episodes=2)
    assert played["draw_rate"] == 1.0 and played["lengths"] == [4, 4]
    env.close()
