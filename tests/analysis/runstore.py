"""Synthetic run directories (config.json and scalars/*.csv) for the analysis tests."""

from __future__ import annotations

import json
from pathlib import Path


def fake_run(
    root: Path,
    name: str,
    *,
    task: str = "ant_navigation",
    method: str = "plain",
    seed: int = 0,
    preset: str = "quick",
    values=(1.0, 2.0, 3.0),
    frames=(10, 20, 30),
    seconds=(1.0, 1.0, 1.0),
    metric: str = "train/episode_return",
    result: dict | None = None,
    **fields,
) -> Path:
    """A run directory; ``fields`` are ``section__key=value`` config entries."""
    config = {
        "seed": seed,
        "preset": preset,
        "task": {"name": task},
        "method": {"name": method},
        "logging": {"output_dir": str(root), "exp_name": name},
    }
    for key, value in fields.items():
        section, field = key.split("__")
        config.setdefault(section, {})[field] = value
    run = root / name
    for series, data in (
        (metric, values),
        ("time/frames", frames),
        ("time/collect_s", seconds),
        ("time/update_s", [0.0] * len(seconds)),
    ):
        path = run / "scalars" / f"{series}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(f"{i + 1},{v}\n" for i, v in enumerate(data)))
    (run / "config.json").write_text(json.dumps(config))
    if result is not None:
        (run / "eval.json").write_text(json.dumps(result))
    return run
