"""Atomic, weights_only-safe checkpoints."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from equievo.utils import checkpoint as ckpt


def make_state(value: float = 1.0) -> dict:
    model = torch.nn.Linear(3, 2)
    torch.nn.init.constant_(model.weight, value)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model(torch.randn(4, 3)).sum().backward()
    opt.step()
    gen = torch.Generator().manual_seed(7)
    return {
        "policy": model.state_dict(),
        "policy_optimizer": opt.state_dict(),
        "normalizer": {"mean": torch.zeros(5), "var": torch.ones(5), "count": 10},
        "rng": {"global": ckpt.get_rng_states(), "env": gen.get_state()},
        "iteration": 3,
        "frames": 1234,
        "config": {
            "ppo": {"lr_policy": 5e-5, "epochs": 10},
            "method": {"name": "equievo"},
            "network": {"hidden": (64, 64)},
            "clip_value": None,
        },
    }


def assert_same(a, b):
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b)
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    else:
        assert a == b


def test_round_trip(tmp_path):
    state = make_state()
    path = ckpt.save_checkpoint(tmp_path / "run" / "ckpt.pt", state)
    loaded = ckpt.load_checkpoint(path)
    assert_same(state, loaded)
    model = torch.nn.Linear(3, 2)
    model.load_state_dict(loaded["policy"])
    opt = torch.optim.Adam(model.parameters())
    opt.load_state_dict(loaded["policy_optimizer"])
    assert [p.name for p in tmp_path.joinpath("run").iterdir()] == ["ckpt.pt"]


def test_interrupted_write_keeps_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "ckpt.pt"
    ckpt.save_checkpoint(path, make_state(1.0))
    real_save = torch.save

    def crashing_save(obj, f, *args, **kwargs):
        f.write(b"partial garbage")
        raise KeyboardInterrupt("killed mid-write")

    monkeypatch.setattr(ckpt.torch, "save", crashing_save)
    with pytest.raises(KeyboardInterrupt):
        ckpt.save_checkpoint(path, make_state(2.0))
    monkeypatch.setattr(ckpt.torch, "save", real_save)
    loaded = ckpt.load_checkpoint(path)
    assert torch.all(loaded["policy"]["weight"] != 2.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt"]  # temp file removed


class NotSafe:
    pass


def test_unsafe_content_rejected(tmp_path):
    with pytest.raises(TypeError, match=r"state\['config'\]\['obj'\].*NotSafe"):
        ckpt.save_checkpoint(tmp_path / "a.pt", {"config": {"obj": NotSafe()}})
    with pytest.raises(TypeError, match="numpy"):
        ckpt.save_checkpoint(tmp_path / "a.pt", {"x": np.zeros(3)})
    assert not (tmp_path / "a.pt").exists()
    # A file written by plain torch.save with an arbitrary object is refused on load.
    torch.save({"obj": NotSafe()}, tmp_path / "b.pt")
    with pytest.raises(ValueError, match="weights_only"):
        ckpt.load_checkpoint(tmp_path / "b.pt")
    with pytest.raises(FileNotFoundError):
        ckpt.load_checkpoint(tmp_path / "missing.pt")


def test_rng_states_round_trip(tmp_path):
    torch.manual_seed(0), random.seed(0), np.random.seed(0)
    ckpt.save_checkpoint(tmp_path / "r.pt", {"rng": ckpt.get_rng_states()})
    expected = (torch.rand(3), random.random(), np.random.rand())
    torch.manual_seed(1), random.seed(1), np.random.seed(1)
    ckpt.set_rng_states(ckpt.load_checkpoint(tmp_path / "r.pt")["rng"])
    got = (torch.rand(3), random.random(), np.random.rand())
    assert torch.equal(expected[0], got[0]) and expected[1:] == got[1:]


# ---- integrity on load ---------------------------------------------------------------


def _big_state() -> dict:
    gen = torch.Generator().manual_seed(0)
    return {"critic": {"weight": torch.randn(256, 256, generator=gen, dtype=torch.float64)}, "iteration": 1}


def _data_record_span(path) -> tuple[int, int]:
    """(start, length) of the largest tensor record's bytes inside the zip file."""
    import zipfile

    with zipfile.ZipFile(path) as archive:
        info = max(archive.infolist(), key=lambda i: i.file_size)
        with open(path, "rb") as f:
            f.seek(info.header_offset + 26)
            name_len, extra_len = int.from_bytes(f.read(2), "little"), int.from_bytes(f.read(2), "little")
    return info.header_offset + 30 + name_len + extra_len, info.file_size


def test_flipped_bytes_in_weight_data_are_refused(tmp_path):
    path = ckpt.save_checkpoint(tmp_path / "c.pt", _big_state())
    start, length = _data_record_span(path)
    raw = bytearray(path.read_bytes())
    gen = np.random.default_rng(0)
    for offset in gen.choice(length, size=2000, replace=False):
        raw[start + offset] ^= 0xFF
    path.write_bytes(bytes(raw))
    # torch.load alone accepts it, with silently changed weights (the bug this guards)
    silently = torch.load(path, weights_only=True)
    assert not torch.equal(silently["critic"]["weight"], _big_state()["critic"]["weight"])
    with pytest.raises(ckpt.CheckpointError, match="damaged.*CRC-32"):
        ckpt.load_checkpoint(path)


def test_undamaged_file_passes_verification(tmp_path):
    # negative control of the test above: the same file before the flips loads unchanged
    path = ckpt.save_checkpoint(tmp_path / "c.pt", _big_state())
    ckpt.verify_checkpoint_file(path)
    assert torch.equal(ckpt.load_checkpoint(path)["critic"]["weight"], _big_state()["critic"]["weight"])


def test_empty_file_is_named(tmp_path):
    (tmp_path / "e.pt").write_bytes(b"")
    with pytest.raises(ckpt.CheckpointError, match="empty"):
        ckpt.load_checkpoint(tmp_path / "e.pt")


@pytest.mark.parametrize("keep", [0.5, 0.99])
def test_truncated_file_is_named(tmp_path, keep):
    path = ckpt.save_checkpoint(tmp_path / "t.pt", _big_state())
    raw = path.read_bytes()
    path.write_bytes(raw[: int(len(raw) * keep)])
    with pytest.raises(ckpt.CheckpointError, match="truncated"):
        ckpt.load_checkpoint(path)


def test_missing_required_keys_are_listed(tmp_path):
    path = ckpt.save_checkpoint(tmp_path / "m.pt", {"actor": {}, "iteration": 2})
    with pytest.raises(ckpt.CheckpointError, match=r"incomplete: missing keys \['critic', 'optimizers'\]"):
        ckpt.load_checkpoint(path, required=("actor", "critic", "optimizers"))
    assert ckpt.load_checkpoint(path, required=("actor",))["iteration"] == 2


def test_unsafe_refusal_names_the_global_without_torch_advice(tmp_path):
    torch.save({"obj": NotSafe()}, tmp_path / "u.pt")
    with pytest.raises(ckpt.CheckpointError) as info:
        ckpt.load_checkpoint(tmp_path / "u.pt")
    message = str(info.value)
    assert "NotSafe" in message and "unsafe" in message
    assert "weights_only=False" not in message and "weights_only` to `False" not in message
    assert info.value.__cause__ is None and info.value.__suppress_context__


def test_committed_run_checkpoint_verifies():
    from pathlib import Path

    paths = sorted((Path(__file__).parents[2] / "docs/runs").glob("*/*/checkpoints/last.pt"))
    if not paths:
        pytest.skip("no committed run checkpoint (a run in progress keeps one in docs/runs)")
    path = paths[0]
    state = ckpt.load_checkpoint(path, required=("actor", "critic", "optimizers", "config"))
    assert state["iteration"] >= 1


class _RunsOsSystem:
    """Pickles to a call of ``os.system`` (a global whose module torch blocks)."""

    def __reduce__(self):
        import os

        return (os.system, ("true",))


def test_blocked_module_refusal_names_the_global_without_torch_advice(tmp_path):
    import os

    torch.save({"obj": _RunsOsSystem()}, tmp_path / "evil.pt")
    with pytest.raises(ckpt.CheckpointError) as info:
        ckpt.load_checkpoint(tmp_path / "evil.pt")
    message = str(info.value)
    assert f"{os.system.__module__}.system" in message and "unsafe" in message  # posix.system
    assert "blocks" in message
    for advice in ("weights_only=False", "weights_only` set to `False", "will likely succeed", "trusted source"):
        assert advice not in message, advice
    assert info.value.__cause__ is None and info.value.__suppress_context__
