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
import re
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


SNAPSHOTS_GROUP = "training snapshots"


def policy_menu(names: list[str]) -> dict[str, dict[str, str]]:
    """The Policy panel's two-level menu over policy ``names``: a group per family, and in
    it one item per member, ``{group: {item: name}}``, in the order of ``names``.

    A shipped policy ``<base>_s<seed>`` is seed ``seed`` of group ``base`` (the shipping
    rule for further seeds), any other shipped name seed 0 of its own group; items are
    the seeds as text, in rising order (the stance PD is group of its own, item "0").
    Training snapshots (``snapshot_name``) make one group, ``SNAPSHOTS_GROUP``, with an
    item per run."""
    shipped = [n for n in names if not n.endswith(SNAPSHOT_SUFFIX)]
    seeded: dict[str, dict[int, str]] = {}
    for n in shipped:
        m = re.fullmatch(r"(.+)_s(\d+)", n)
        base, seed = (m.group(1), int(m.group(2))) if m else (n, 0)
        seeded.setdefault(base, {})[seed] = n
    menu: dict[str, dict[str, str]] = {}
    for base, seeds in seeded.items():
        menu[base] = {str(s): seeds[s] for s in sorted(seeds)}
    snaps = {n.removesuffix(SNAPSHOT_SUFFIX): n for n in names if n.endswith(SNAPSHOT_SUFFIX)}
    if snaps:
        menu[SNAPSHOTS_GROUP] = snaps
    return menu


def menu_position(menu: dict[str, dict[str, str]], name: str) -> tuple[str, str]:
    """The (group, item) of ``name`` in ``policy_menu``'s menu; KeyError if absent."""
    for group, items in menu.items():
        for item, n in items.items():
            if n == name:
                return group, item
    raise KeyError(f"{name!r} is not in the policy menu")
