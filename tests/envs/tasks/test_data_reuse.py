"""``MjData`` reuse in ``BatchedPhysics``: exact against fresh datas, nothing leaks across episodes."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import Compose, TransformedEnv

from equievo import keys
from equievo.envs import AntNavigation, AttributeStage, StructureStage, preset
from equievo.envs.scene.builder import SceneOptions, compile_scene
from equievo.envs.scene.physics import BatchedPhysics

N = 32
# Everything a step reads or an episode accumulates, beside the state itself.
_FIELDS = (
    "qpos",
    "qvel",
    "act",
    "qacc_warmstart",
    "ctrl",
    "qfrc_applied",
    "xfrc_applied",
    "mocap_pos",
    "mocap_quat",
    "qacc",
    "xpos",
    "cvel",
    "efc_force",
    "contact",
)


def _model(name):
    model, scene = compile_scene([preset(name)], SceneOptions(goal_marker=True), max_nodes=N)
    return model, scene[0]


def _state_fields(data: mujoco.MjData) -> dict[str, np.ndarray]:
    out = {name: np.array(getattr(data, name), copy=True) for name in _FIELDS if name != "contact"}
    out["time"] = np.array(data.time)
    out["ncon"] = np.array(data.ncon)
    out["nefc"] = np.array(data.nefc)
    out["warning"] = np.array([w.number for w in data.warning])
    return out


def _run_switches(spare_datas: int):
    """Element 0 runs ant -> atomic -> ant -> ant (reset) with controls; returns its states and datas."""
    ant, atomic = _model("ant_no_aux"), _model("atomic")
    phys = BatchedPhysics(2, N, frame_skip=4, num_threads=1, spare_datas=spare_datas)
    rng = np.random.default_rng(0)
    states, datas = [], []
    for model, index in (ant, atomic, ant, ant):
        data = phys.set_element(0, model, index)
        phys.set_element(1, *atomic)
        datas.append(data)
        data.qpos[2] = index.rest_height
        phys.forward([0, 1])
        for _ in range(30):  # standing on the floor: contacts and warmstart
            phys.set_control(rng.uniform(-0.3, 0.3, (2, N * 3)))
            phys.step(np.array([True, True]))
            states.append(_state_fields(phys.datas[0]))
        states.append({"body": phys.body_state().position.clone().numpy()})
    return states, datas, phys


def test_reuse_is_bit_identical_to_fresh_datas_across_model_switches():
    reused, reused_datas, phys = _run_switches(spare_datas=4)
    fresh, fresh_datas, phys_fresh = _run_switches(spare_datas=0)
    assert reused_datas[2] is reused_datas[0]  # back on the ant: its first data was taken again
    assert fresh_datas[2] is not fresh_datas[0]
    assert any(s.get("ncon", 0) > 0 for s in reused)  # the floor was touched
    assert len(reused) == len(fresh)
    for a, b in zip(reused, fresh, strict=True):
        for name in a:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    phys.close()
    phys_fresh.close()


def test_reused_data_starts_as_a_new_data():
    ant, atomic = _model("ant_no_aux"), _model("atomic")
    phys = BatchedPhysics(1, N, frame_skip=5, num_threads=1)
    data = phys.set_element(0, *ant)
    data.qpos[2] = ant[1].rest_height
    data.mocap_pos[:] = 3.0
    phys.forward([0])
    for _ in range(10):
        phys.set_control(np.full((1, N * 3), 0.2))
        phys.step(np.array([True]))
    assert data.ncon > 0 and np.abs(data.qacc_warmstart).sum() > 0 and data.time > 0  # dirty
    phys.set_element(0, *atomic)
    assert phys.num_spare_datas == 1
    again = phys.set_element(0, *ant)
    assert again is data and phys.num_spare_datas == 1  # the atomic's data is now the spare
    new = mujoco.MjData(ant[0])
    got, expected = _state_fields(again), _state_fields(new)
    for name in expected:
        if name in ("qacc", "xpos", "cvel", "efc_force"):
            continue  # outputs of the next forward pass
        np.testing.assert_array_equal(got[name], expected[name], err_msg=name)
    assert again.ncon == 0 and again.nefc == 0
    phys.close()


def test_spare_limit_and_forget():
    ant, atomic, humanoid, ant2 = (
        _model(name) for name in ("ant_no_aux", "atomic", "humanoid", "ant_no_aux")
    )  # ant2: another model
    phys = BatchedPhysics(1, N, frame_skip=1, num_threads=1, spare_datas=2)
    first = phys.set_element(0, *ant)
    for model in (atomic, humanoid, ant2):
        phys.set_element(0, *model)
    assert phys.num_spare_datas == 2  # spares of atomic and humanoid; the ant's (oldest) was dropped
    assert phys.set_element(0, *ant) is not first
    assert phys.num_spare_datas == 2  # humanoid's and ant2's; atomic's dropped
    ant_data = phys.datas[0]
    phys.set_element(0, *humanoid)  # takes humanoid's spare, gives the ant's
    phys.forget(ant2[0])
    phys.forget(atomic[0])  # none kept: no-op
    assert phys.num_spare_datas == 1
    assert phys.set_element(0, *ant) is ant_data and phys.num_spare_datas == 1
    with pytest.raises(ValueError, match="spare_datas"):
        BatchedPhysics(1, N, 1, spare_datas=-1)
    phys.close()
    assert phys.num_spare_datas == 0


def _coevo(spare_datas):
    env = AntNavigation(batch_size=[6], morphology="atomic", max_control_steps=4, seed=11, num_threads=2)
    env._physics.spare_datas = spare_datas
    return TransformedEnv(env, Compose(StructureStage(2), AttributeStage(1)))


def test_coevolution_rollout_with_reuse_equals_fresh_datas():
    """Rebuilds into evolved bodies, resets back to the start body and rebuilds again."""
    runs = []
    for spare in (64, 0):
        env = _coevo(spare)
        physics = env.base_env._physics
        torch.manual_seed(5)  # rand_action draws from the global generator
        td = env.reset()
        frames, held = [], {}
        for _ in range(24):
            out, td = env.step_and_maybe_reset(env.rand_action(td))
            frames += [out["next", k].clone() for k in (keys.NODE_SCALARS, keys.NODE_VECTORS, keys.REWARD, keys.BONE)]
            held.update({id(d): d for d in physics.datas})  # references kept: ids stay unique
        frames += [torch.from_numpy(np.concatenate([d.qpos, d.qvel, d.qacc_warmstart])) for d in physics.datas]
        runs.append((frames, len(held)))
        env.close()
    (reused, reused_count), (fresh, fresh_count) = runs
    assert reused_count < fresh_count  # datas were taken again
    assert len(reused) == len(fresh)
    assert all(torch.equal(a, b) for a, b in zip(reused, fresh, strict=True))
