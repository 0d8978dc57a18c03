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

    def read_config(self) -> dict:
        """The entry's ``config.json``, read without loading the checkpoint; {} when
        there is none."""
        cfg = (self.path if self.path.is_dir() else self.path.parent) / "config.json"
        return json.loads(cfg.read_text()) if cfg.is_file() else {}

    @property
    def is_student(self) -> bool:
        """Whether the entry's run distilled a student (``read_config``; False when the
        config is unreadable)."""
        try:
            return "student" in self.read_config()["runner"]
        except (OSError, ValueError, KeyError, TypeError):
            return False


def default_policy(root: Path = POLICIES_DIR) -> str | None:
    """The manifest's first entry whose checkpoint is there (the app starts with it)."""
    shipped = [n for n, e in available_policies(root).items() if not e.snapshot]
    return shipped[0] if shipped else None


def read_manifest(root: Path = POLICIES_DIR) -> dict[str, dict]:
    """The entries of ``root / "manifest.json"`` as written ({} when there is none)."""
    manifest = root / "manifest.json"
    if not manifest.is_file():
        return {}
    try:
        return json.loads(manifest.read_text())
    except ValueError as e:
        raise ValueError(f"{manifest}: not valid JSON ({e})") from e


def available_policies(root: Path = POLICIES_DIR) -> dict[str, PolicyEntry]:
    out: dict[str, PolicyEntry] = {}
    for name, e in read_manifest(root).items():
        path = root / e["path"]
        if path.exists():
            mode = e.get("wrench_input", "prediction")
            if mode not in WRENCH_INPUTS:
                raise ValueError(
                    f"{root / 'manifest.json'}: {name!r} has wrench_input {mode!r}; "
                    f"valid: {WRENCH_INPUTS}"
                )
            out[name] = PolicyEntry(name, path, e.get("description", ""), mode)
    for ckpt in sorted((root / "runs").glob("*/latest.pt")):
        name = snapshot_name(ckpt.parent.name)
        about = "latest checkpoint of a training run"
        out.setdefault(name, PolicyEntry(name, ckpt.parent, about, snapshot=True))
    return out
