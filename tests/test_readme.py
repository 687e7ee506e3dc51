"""Runs the README's pipeline code block, so the documented example stays true."""

import re
from pathlib import Path

import torch

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_pipeline_block_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    pipeline = [b for b in blocks if "Collector(" in b]
    assert len(pipeline) == 1, "expected one pipeline block in README.md"
    namespace: dict = {}
    exec(compile(pipeline[0], str(README), "exec"), namespace)
    loss_td, applied = namespace["loss_td"], namespace["applied"]
    assert applied and set(loss_td.keys()) >= {"loss_objective", "loss_critic"}
    # the loop is the training loop: the observation normalisers took the batches in
    for name in ("actor", "critic"):
        norms = [m for m in namespace[name].modules() if type(m).__name__ == "GraphObsNormalizer"]
        assert norms, f"{name}: no observation normaliser"
        for norm in norms:
            assert float(norm.count) > 0, f"{name}: the normaliser's count stayed 0"
            assert not torch.equal(norm.scalar_mean, torch.zeros_like(norm.scalar_mean)), name
    # and it says what it learned, one line per iteration
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("iteration")]
    assert len(lines) == 2 and all("return" in line for line in lines), lines
