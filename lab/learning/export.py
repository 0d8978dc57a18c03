"""TorchScript export of a student: inference with torch alone (no rsl-rl, no lab).

    python -m lab.learning.export --policy policies/ours [--out policies/ours/policy.ts]

The exported module is one deterministic control step with its recurrent state passed
explicitly, so any caller can keep, reset or batch it:

    action, wrench, h_belief, h_wrench = step(proprio, height_scan_noisy, wrench_noisy,
                                              h_belief, h_wrench)

- inputs are the raw (unnormalised) observation groups, (N, width) each, in the widths
  of the policy's ``config.json`` layout; ``wrench_noisy`` is read only by the variants
  with a wrench stream (pass any (N, width) tensor otherwise);
- ``h_belief`` is (1, N, belief hidden) and ``h_wrench`` (1, N, wrench hidden), zeros at
  an episode start (``initial_state``); a variant whose wrench stream is not recurrent
  passes ``h_wrench`` through unchanged;
- ``action`` (N, 16) is the mean of the student's action distribution and ``wrench``
  (N, 6) its decoded current external wrench on the base (N, Nm; base frame).

The module's ``meta`` attribute (a JSON string) records the input widths, the hidden
sizes, the variant and the checkpoint it came from.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

from lab.learning.policy import STEP_INPUTS, LoadedPolicy, PolicyLoadError, load_policy
from lab.learning.student import TwoStreamStudent

INPUTS = STEP_INPUTS


def export_student(policy: LoadedPolicy) -> torch.jit.ScriptModule:
    """The student of ``policy`` as a TorchScript step (``TwoStreamStudent.traced_step``) with
    its ``meta`` (module docstring)."""
    student = policy.actor
    if not isinstance(student, TwoStreamStudent):
        raise PolicyLoadError(f"{policy.path}: not a student policy (a teacher has no export)")
    widths = policy.input_widths()
    traced = student.traced_step(widths)
    hb, hw = student.hidden_sizes
    meta = {
        "variant": student.variant,
        "inputs": dict(zip(INPUTS, widths, strict=True)),
        "h_belief": hb,
        "h_wrench": hw,
        "source": str(policy.path),
        "iteration": policy.iteration,
    }
    traced.meta = json.dumps(meta)  # pyright: ignore[reportAttributeAccessIssue]
    return traced


def save_export(policy: LoadedPolicy, out: Path) -> Path:
    """Export ``policy`` (``export_student``) to ``out``, its ``meta`` as ``meta.json``."""
    traced = export_student(policy)
    meta = traced.meta  # pyright: ignore[reportAttributeAccessIssue]
    torch.jit.save(traced, str(out), _extra_files={"meta.json": meta})
    return out


def load_export(path: Path) -> tuple[torch.jit.ScriptModule, dict]:
    """A saved export and its ``meta`` (module docstring); torch alone."""
    extra = {"meta.json": ""}
    try:
        module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
        meta = json.loads(extra["meta.json"])
    except Exception as e:
        raise PolicyLoadError(f"{path}: not a readable TorchScript export ({e})") from e
    return module, meta


@dataclass
class ExportArgs:
    """Export a student policy to TorchScript."""

    policy: Path  # a shipped student directory, a run directory or a checkpoint
    out: Path | None = None  # default: policy.ts next to the checkpoint


def main() -> None:
    args = tyro.cli(ExportArgs)
    try:
        policy = load_policy(args.policy)
        out = args.out or policy.path.parent / "policy.ts"
        save_export(policy, out)
    except PolicyLoadError as e:
        raise SystemExit(str(e)) from None
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
