"""An experiment's result file, ``results/NAME/result.json``.

It holds ``{"experiment", "command", "commit", "quick", "seeds", "policies" (each policy's
manifest entry and ``shipped`` record), "results", "wall_s", "jobs"}``, where ``"jobs"``
counts the jobs computed by this run and those reused from an earlier one, with the
commits these ran at and the job code all of them ran (``lab.experiments.common``); the
experiment's plots go beside it.
``lab.experiments.report`` builds ``results/REPORT.md`` from these files alone.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lab.experiments.common import ExperimentContext
from lab.paths import RESULTS_DIR, experiment_code, git_commit


def manifest_entries(names: Sequence[str]) -> dict[str, dict]:
    """The manifest entry of each policy name, with its ``shipped`` record."""
    from lab.learning.manifest import available_policies, read_manifest

    manifest, entries = read_manifest(), available_policies()
    out = {}
    for n in names:
        if n not in manifest:
            raise ValueError(f"policy {n!r} is not shipped; shipped: {sorted(manifest)}")
        entry = dict(manifest[n])
        config = entries[n].read_config() if n in entries else {}
        shipped = config.get("shipped", {})
        entry["shipped"] = {k: v for k, v in shipped.items() if k != "evaluation"}
        out[n] = entry
    return out


def _finite(x: Any) -> Any:
    """``x`` with every non-finite float (NaN, inf) as None: plain JSON."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_result(
    name: str, ctx: ExperimentContext, policies: Sequence[str], results: dict, wall_s: float
) -> Path:
    """Write ``ctx.out / NAME / result.json`` (module docstring); returns its path."""
    d = ctx.out / name
    d.mkdir(parents=True, exist_ok=True)
    doc = {
        "experiment": name,
        "command": "python -m lab.experiments " + " ".join(sys.argv[1:]),
        "commit": git_commit(),
        "quick": ctx.quick,
        "seeds": ctx.seeds,
        "policies": manifest_entries(policies),
        "results": _finite(results),
        "wall_s": round(wall_s, 1),
        "jobs": {"reused": 0, "computed": 0, "commits": [], "code": experiment_code()}
        | ctx.reused.get(name, {}),
    }
    path = d / "result.json"
    path.write_text(json.dumps(doc, indent=1, default=float, allow_nan=False) + "\n")
    return path


def read_result(name: str, root: Path = RESULTS_DIR) -> dict | None:
    """``root / NAME / result.json``, None when the experiment has not been run."""
    path = root / name / "result.json"
    return json.loads(path.read_text()) if path.is_file() else None
