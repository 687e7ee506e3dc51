"""Compare two dumps of ``tests/golden/dump.py``: tensors bitwise, texts exactly."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

#: Entries that differ between two runs of the same code: the global Python and numpy RNG
#: states a checkpoint saves, which no script seeds (they start from OS entropy).
UNSEEDED = ("/rng/python", "/rng/numpy")


def same(a, b, path: str, diffs: list[str]) -> None:
    if any(part in path for part in UNSEEDED):
        return
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        ok = (
            isinstance(a, torch.Tensor)
            and isinstance(b, torch.Tensor)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and bool((a.view(-1).view(torch.uint8) == b.view(-1).view(torch.uint8)).all())
            if a.dtype != torch.bool
            else torch.equal(a, b)
        )
        if not ok:
            diffs.append(path)
    elif isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b), key=str):
            if key not in a or key not in b:
                diffs.append(f"{path}/{key} (only in {'B' if key not in a else 'A'})")
            else:
                same(a[key], b[key], f"{path}/{key}", diffs)
    elif isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            same(x, y, f"{path}[{i}]", diffs)
    elif a != b:
        diffs.append(f"{path}: {a!r} != {b!r}"[:400])


def main(a: str, b: str) -> int:
    a, b = Path(a), Path(b)
    diffs: list[str] = []
    names = sorted({p.name for p in a.glob("*.pt")} | {p.name for p in b.glob("*.pt")})
    for name in names:
        if not (a / name).exists() or not (b / name).exists():
            diffs.append(f"{name}: missing on one side")
            continue
        same(torch.load(a / name, weights_only=False), torch.load(b / name, weights_only=False), name, diffs)
    same(json.loads((a / "report.json").read_text()), json.loads((b / "report.json").read_text()), "report", diffs)
    print(f"{len(names)} tensor files compared (skipping {UNSEEDED}); {len(diffs)} differences")
    for line in diffs:
        print("  " + line)
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
