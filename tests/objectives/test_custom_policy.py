"""The README's own-policy block: plain TorchRL modules + MaskedNormal train with CoEvolutionPPOLoss."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from equievo import keys

README = Path(__file__).resolve().parents[2] / "README.md"


def _run_readme_policy_block() -> dict:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    custom = [b for b in blocks if "ProbabilisticActor(" in b]
    assert len(custom) == 1, "expected one own-policy block in README.md"
    namespace: dict = {}
    exec(compile(custom[0], str(README), "exec"), namespace)
    return namespace


@pytest.mark.slow
def test_readme_custom_policy_trains_and_ignores_padding():
    torch.manual_seed(0)
    ns = _run_readme_policy_block()
    policy, batch, loss_td = ns["policy"], ns["batch"], ns["loss_td"]
    assert ns["applied"]
    assert all(torch.isfinite(loss_td[k]) for k in ("loss_objective", "loss_critic"))
    assert loss_td["count_control"] == batch.numel()  # no design stages: every sample is control

    flat = batch.reshape(-1)
    with torch.no_grad():
        lp = policy.get_dist(flat.clone()).log_prob(flat.get(keys.ACTION))
    used = flat.get(keys.ACTUATOR_MASK) & flat.get(keys.NODE_MASK)[..., None]
    assert (~used).any() and used.any()
    assert (flat.get(keys.ACTION)[~used] == 0).all()  # unused entries are sampled as zeros

    def log_prob_with(action):
        with torch.no_grad():
            return policy.get_dist(flat.clone()).log_prob(action)

    action = flat.get(keys.ACTION)
    unused = torch.where(used, action, action + 5.0)
    torch.testing.assert_close(log_prob_with(unused), lp, atol=0, rtol=0)
    changed = torch.where(used, action + 0.5, action)  # negative control: used entries count
    assert (log_prob_with(changed) != lp).all()
