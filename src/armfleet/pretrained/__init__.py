"""Meta-models that ship with armfleet (package data), usable right after installing: ``armfleet models`` lists
them, ``armfleet adapt --model NAME`` uses one. Each is a self-contained model directory
(:func:`armfleet.policy.adapted.save_model`) whose config records the command and commit that made it and the
reaching errors measured on its run's novel robots (``MODEL.md`` beside it says the same in words)."""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).parent


def available() -> list[dict]:
    """One entry per shipped model: name, path, method, the model's ``about`` fields."""
    out = []
    for d in sorted(p for p in ROOT.iterdir() if (p / "config.json").is_file()):
        cfg = json.loads((d / "config.json").read_text())["config"]
        out.append({"name": d.name, "path": d, "method": cfg["method"]["method"], **cfg.get("about", {})})
    return out


def pretrained_path(name: str) -> Path | None:
    """The directory of the shipped model ``name``, or None."""
    path = ROOT / name
    return path if name and "/" not in name and (path / "config.json").is_file() else None
