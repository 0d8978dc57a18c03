"""The policies a user can pick: ``policies/manifest.json`` plus training snapshots.

``manifest.json`` lists shipped policies ``{"name": {"path": ..., "description": ...}}``
(paths relative to ``policies/``); every ``policies/runs/<run>/latest.pt`` is offered too,
as "<run> (training snapshot)". Nothing is loaded here: ``load_policy`` does that.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from lab.paths import POLICIES_DIR


@dataclass(frozen=True)
class PolicyEntry:
    name: str
    path: Path
    description: str


def available_policies(root: Path = POLICIES_DIR) -> dict[str, PolicyEntry]:
    out: dict[str, PolicyEntry] = {}
    manifest = root / "manifest.json"
    if manifest.is_file():
        try:
            entries = json.loads(manifest.read_text())
        except ValueError as e:
            raise ValueError(f"{manifest}: not valid JSON ({e})") from e
        for name, e in entries.items():
            path = root / e["path"]
            if path.exists():
                out[name] = PolicyEntry(name, path, e.get("description", ""))
    for ckpt in sorted((root / "runs").glob("*/latest.pt")):
        name = f"{ckpt.parent.name} (training snapshot)"
        out.setdefault(name, PolicyEntry(name, ckpt.parent, "latest checkpoint of a training run"))
    return out
