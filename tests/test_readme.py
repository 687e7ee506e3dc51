"""Runs the README's pipeline code block, so the documented example stays true."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_pipeline_block_runs():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    pipeline = [b for b in blocks if "Collector(" in b]
    assert len(pipeline) == 1, "expected one pipeline block in README.md"
    namespace: dict = {}
    exec(compile(pipeline[0], str(README), "exec"), namespace)
    loss_td, applied = namespace["loss_td"], namespace["applied"]
    assert applied and set(loss_td.keys()) >= {"loss_objective", "loss_critic"}
