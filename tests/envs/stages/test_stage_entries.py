"""``equievo.envs.stages.entries``: owned nested writes and the batch shape of a key's group."""

import torch
from tensordict import TensorDict
from torchrl.data import Composite, Unbounded

from equievo import keys
from equievo.envs.stages.entries import group_shape, set_owned


def test_group_shape_of_per_agent_and_single_agent_keys():
    td = TensorDict({"agents": TensorDict({"design": TensorDict({}, [3, 2])}, [3, 2])}, [3])
    assert group_shape(td, keys.AGENT_ATTRIBUTE_STEPS_LEFT) == torch.Size([3, 2])
    assert group_shape(td, keys.ATTRIBUTE_STEPS_LEFT) == torch.Size([3])  # no "design" group at the root
    spec = Composite(shape=(3,))
    spec[keys.AGENT_STAGE] = Unbounded(shape=(3, 2))  # the groups a nested set makes have the root shape
    assert group_shape(spec, keys.AGENT_ATTRIBUTE_STEPS_LEFT) == torch.Size([3])
    assert group_shape(spec, "flat") == torch.Size([3])


def test_set_owned_leaves_the_callers_sub_tensordicts_alone():
    caller = TensorDict({"design": TensorDict({"stage": torch.zeros(2), "other": torch.ones(2)}, [2])}, [2])

    def shared_root():  # a new root holding the caller's own sub-TensorDict
        return TensorDict({"design": caller["design"]}, [2])

    owned = shared_root()
    set_owned(owned, ("design", "stage"), torch.full((2,), 5.0))
    assert owned["design", "stage"].tolist() == [5.0, 5.0]
    assert owned["design", "other"] is caller["design", "other"]  # the other leaves are shared, not copied
    assert caller["design", "stage"].tolist() == [0.0, 0.0]
    set_owned(owned, ("new", "deep", "key"), torch.ones(2))  # missing groups are created
    assert owned["new", "deep", "key"].tolist() == [1.0, 1.0] and "new" not in caller.keys()
    shared_root().set(("design", "stage"), torch.full((2,), 7.0))  # negative control: a plain nested set writes through
    assert caller["design", "stage"].tolist() == [7.0, 7.0]
