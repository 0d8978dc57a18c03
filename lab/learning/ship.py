"""Ship a training run's policy: ``python -m lab.learning.ship --run RUN --name NAME``.

Copies ``policies/runs/<RUN>/latest.pt`` (or ``--checkpoint``, another snapshot of that
run) to ``policies/<NAME>/policy.pt`` without the optimizer and critic (inference only
needs the actor), writes ``policies/<NAME>/config.json`` (the run's resolved config and
observation layout, plus the iteration, env steps, the training command and commit, and
the run's ``evals.csv`` row for that iteration when there is one), and adds ``NAME`` to
``policies/manifest.json`` with its description, where the app's Policy panel finds it.
A student also gets ``policy.ts``, its TorchScript export (``lab.learning.export``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

from lab.learning.manifest import POLICIES_DIR, read_manifest
from lab.learning.policy import load_policy
from lab.learning.progress import wall_s_at


def ship(
    run: str,
    name: str,
    description: str,
    root: Path = POLICIES_DIR,
    checkpoint: str = "latest.pt",
    first: bool = False,
) -> Path:
    src = root / "runs" / run
    if not checkpoint.endswith(".pt") or Path(checkpoint).name != checkpoint:
        raise ValueError(f"--checkpoint must be a .pt file name in {src}, got {checkpoint!r}")
    if not (src / checkpoint).is_file() or not (src / "config.json").is_file():
        raise ValueError(f"{src}: no {checkpoint} + config.json (is {run!r} a training run?)")
    if not name or "/" in name or name in ("runs", "manifest.json"):
        raise ValueError(f"invalid policy name {name!r}: a plain directory name is needed")
    ckpt = torch.load(src / checkpoint, weights_only=False, map_location="cpu")
    config = json.loads((src / "config.json").read_text())
    infos = ckpt.get("infos") or {}
    config["shipped"] = {
        "name": name,
        "run": run,
        "checkpoint": checkpoint,
        "variant": (config.get("args") or {}).get("variant", config.get("kind")),
        "seed": (config.get("args") or {}).get("seed"),
        "iteration": int(ckpt.get("iter", 0)),
        "env_steps": int(infos.get("env_steps", 0)),
        "train_wall_s": wall_s_at(src / "progress.csv", int(ckpt.get("iter", 0)) + 1),
    }
    evals = src / "evals.csv"
    if evals.is_file():
        import csv

        with open(evals, newline="") as f:
            done = int(ckpt.get("iter", -1)) + 1
            rows = [
                r
                for r in csv.DictReader(f)
                if int(r["iteration"]) == done and r.get("kind", "criteria") in ("", "criteria")
            ]
        if rows:
            config["shipped"]["evaluation"] = rows[-1]
    dst = root / name
    dst.mkdir(parents=True, exist_ok=True)
    key = "student_state_dict" if "student_state_dict" in ckpt else "actor_state_dict"
    actor_only = {key: ckpt[key], "iter": ckpt.get("iter", 0)}
    torch.save(actor_only, dst / "policy.pt")
    (dst / "config.json").write_text(json.dumps(config, indent=1, default=str))
    loaded = load_policy(dst)  # refuse to list something that does not load
    if loaded.is_student:  # the torch-only export beside it
        from lab.learning.export import save_export

        save_export(loaded, dst / "policy.ts")
    manifest_path = root / "manifest.json"
    manifest = read_manifest(root)
    entry = {"path": name, "description": description}
    if first:  # the manifest's first entry is the app's default policy
        manifest = {name: entry, **{k: v for k, v in manifest.items() if k != name}}
    else:
        manifest[name] = entry
    manifest_path.write_text(json.dumps(manifest, indent=1) + "\n")
    return dst


@dataclass
class ShipArgs:
    """Ship a training run's policy into policies/."""

    run: str  # a directory under policies/runs/
    name: str  # the policy's name in the manifest
    description: str = ""  # shown in the app's Policy panel
    checkpoint: str = "latest.pt"  # a file in the run's directory
    first: bool = False  # list it first: the app's default policy


def main() -> None:
    a = tyro.cli(ShipArgs)
    try:
        dst = ship(a.run, a.name, a.description, checkpoint=a.checkpoint, first=a.first)
        print(f"shipped to {dst}")
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None


if __name__ == "__main__":
    main()
