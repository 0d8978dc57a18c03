"""The policies a user can pick: ``policies/manifest.json`` plus training snapshots.

``manifest.json`` lists shipped policies ``{"name": {"path": ..., "description": ...}}``
(paths relative to ``policies/``), optionally with ``"wrench_input": "decoded"`` (a
deployment mode of a shipped student: ``LoadedPolicy.wrench_input``); every
``policies/runs/<run>/latest.pt`` is offered too, as ``snapshot_name(run)`` =
"<run> (training snapshot)", an entry with ``snapshot`` set. The
first entry of the manifest is the app's default policy. ``PolicyEntry.load`` is the one
way the app, the evaluations and the experiments load a policy by name.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from lab.learning.policy import WRENCH_INPUTS, LoadedPolicy, load_policy
from lab.paths import POLICIES_DIR

SNAPSHOT_SUFFIX = " (training snapshot)"


def snapshot_name(run: str) -> str:
    """The entry name of training run ``run``'s latest checkpoint."""
    return run + SNAPSHOT_SUFFIX


@dataclass(frozen=True)
class PolicyEntry:
    name: str
    path: Path
    description: str
    wrench_input: str = "prediction"
    snapshot: bool = False  # a training run's latest.pt, not a shipped policy

    def load(self) -> LoadedPolicy:
        """The policy, deployed as the entry says (raises ``PolicyLoadError``)."""
        return load_policy(self.path, self.wrench_input)

    @property
    def is_student(self) -> bool:
        """Whether the entry's run distilled a student (read from its ``config.json``
        without loading the checkpoint; False when the config is unreadable)."""
        cfg = (self.path if self.path.is_dir() else self.path.parent) / "config.json"
        try:
            return "student" in json.loads(cfg.read_text())["runner"]
        except (OSError, ValueError, KeyError, TypeError):
            return False


def default_policy(root: Path = POLICIES_DIR) -> str | None:
    """The manifest's first entry whose checkpoint is there (the app starts with it)."""
    shipped = [n for n, e in available_policies(root).items() if not e.snapshot]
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
        name = snapshot_name(ckpt.parent.name)
        about = "latest checkpoint of a training run"
        out.setdefault(name, PolicyEntry(name, ckpt.parent, about, snapshot=True))
    return out
