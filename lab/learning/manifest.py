"""The policies a user can pick: ``policies/manifest.json`` plus training snapshots.

``manifest.json`` lists shipped policies ``{"name": {"path": ..., "description": ...}}``
(paths relative to ``policies/``), optionally with ``"wrench_input": "decoded"`` (a
deployment mode of a shipped student: ``LoadedPolicy.wrench_input``); every
``policies/runs/<run>/latest.pt`` is offered too, as "<run> (training snapshot)". The
first entry of the manifest is the app's default policy. ``PolicyEntry.load`` is the one
way the app, the evaluations and the experiments load a policy by name.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from lab.learning.policy import WRENCH_INPUTS, LoadedPolicy, load_policy
from lab.paths import POLICIES_DIR


@dataclass(frozen=True)
class PolicyEntry:
    name: str
    path: Path
    description: str
    wrench_input: str = "prediction"

    def load(self) -> LoadedPolicy:
        """The policy, deployed as the entry says (raises ``PolicyLoadError``)."""
        return load_policy(self.path, self.wrench_input)


def default_policy(root: Path = POLICIES_DIR) -> str | None:
    """The manifest's first entry whose checkpoint is there (the app starts with it)."""
    shipped = [n for n in available_policies(root) if not n.endswith("(training snapshot)")]
    return shipped[0] if shipped else None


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
                mode = e.get("wrench_input", "prediction")
                if mode not in WRENCH_INPUTS:
                    raise ValueError(
                        f"{manifest}: {name!r} has wrench_input {mode!r}; valid: {WRENCH_INPUTS}"
                    )
                out[name] = PolicyEntry(name, path, e.get("description", ""), mode)
    for ckpt in sorted((root / "runs").glob("*/latest.pt")):
        name = f"{ckpt.parent.name} (training snapshot)"
        out.setdefault(name, PolicyEntry(name, ckpt.parent, "latest checkpoint of a training run"))
    return out
