"""How far a four-leg scene and its rotated / mirrored copies drift apart, per friction cone.

The rollouts of ``tests/envs/test_friction_cone.py`` (random start near the floor, the same
uniform random controls for the three copies, ``frame_skip`` 5), over several horizons
and seeds; prints the median and largest deviation of the root position (m) and of the
hinge angles (rad) after 20, 100, 200, 300, 500 and 1000 control steps. Run it as::

    python benchmarks/friction_cone_drift.py [seeds=5]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "envs"))

from test_friction_cone import FRAME_SKIP, N, _rot_z, rotated_state, start_state  # noqa: E402

from equievo.envs import compile_scene, preset  # noqa: E402
from equievo.envs.scene.builder import SceneOptions  # noqa: E402
from equievo.testing.mirror import mirror_morphology, mirror_state, vertical_mirror  # noqa: E402

HORIZONS = (20, 100, 200, 300, 500, 1000)


def drift(cone: str, seed: int) -> dict[int, dict[str, float]]:
    body = preset("four_leg")
    options = SceneOptions(friction_cone=cone)
    model, index = compile_scene([body], options, max_nodes=N)
    model_m, index_m = compile_scene([mirror_morphology(body)], options, max_nodes=N)
    rot, mirror = _rot_z(0.7), vertical_mirror(0.3)
    qpos, qvel = start_state(model, seed)
    data, data_r, data_m = mujoco.MjData(model), mujoco.MjData(model), mujoco.MjData(model_m)
    data.qpos[:], data.qvel[:] = qpos, qvel
    data_r.qpos[:], data_r.qvel[:] = rotated_state(qpos, qvel, rot)
    data_m.qpos[:], data_m.qvel[:] = mirror_state(qpos, qvel, index[0], index_m[0], mirror)
    rng = np.random.default_rng(seed + 1)
    out = {}
    for step in range(1, max(HORIZONS) + 1):
        ctrl = rng.uniform(-1, 1, size=model.nu)
        data.ctrl[:], data_r.ctrl[:], data_m.ctrl[:] = ctrl, ctrl, ctrl
        for d, m in ((data, model), (data_r, model), (data_m, model_m)):
            mujoco.mj_step(m, d, nstep=FRAME_SKIP)
        if step in HORIZONS:
            er, _ = rotated_state(data.qpos, data.qvel, rot)
            em, _ = mirror_state(data.qpos, data.qvel, index[0], index_m[0], mirror)
            out[step] = {
                "root_rotated": float(np.linalg.norm(data_r.qpos[:3] - er[:3])),
                "root_mirrored": float(np.linalg.norm(data_m.qpos[:3] - em[:3])),
                "hinge_rotated": float(np.abs(data_r.qpos[7:] - er[7:]).max()),
                "hinge_mirrored": float(np.abs(data_m.qpos[7:] - em[7:]).max()),
            }
    return out


def main(argv: list[str] | None = None) -> dict:
    args = dict(a.split("=", 1) for a in (sys.argv[1:] if argv is None else argv))
    seeds = int(args.get("seeds", 5))
    result = {}
    for cone in ("pyramidal", "elliptic"):
        runs = [drift(cone, s) for s in range(seeds)]
        result[cone] = {
            h: {
                k: {"median": float(np.median([r[h][k] for r in runs])), "max": float(max(r[h][k] for r in runs))}
                for k in runs[0][h]
            }
            for h in HORIZONS
        }
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
