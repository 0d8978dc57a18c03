"""Export of a policy: a student to TorchScript (torch alone: no rsl-rl, no lab) or ONNX,
the teacher to ONNX.

    python -m lab.learning.export --policy policies/ours [--format torchscript|onnx]
                                  [--out policies/ours/policy.ts]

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

``--format onnx`` writes the same step as an ONNX graph (opset 18, the batch size N free)
for runtimes outside Python, for students and for the teacher:

- a student: inputs ``proprio``, ``height_scan_noisy``, ``wrench_noisy``, ``h_belief``,
  ``h_wrench``; outputs ``action``, ``wrench``, ``h_belief_out``, ``h_wrench_out``, as above;
- the teacher: input ``obs``, its observation groups concatenated in the order of the
  metadata's ``inputs`` (raw, unnormalised); output ``action`` (N, 16), the mean.

The graph applies the observation normaliser itself. Its metadata (``metadata_props``,
key ``alma``, a JSON string) records the kind, the variant, each input's width and
observation terms (name, width) in order, the hidden sizes, the normaliser's mean and std
per input, and the source checkpoint.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, cast

import torch
import tyro

from lab.learning.policy import STEP_INPUTS, LoadedPolicy, PolicyLoadError, load_policy
from lab.learning.student import TwoStreamStudent
from lab.learning.student_step import StudentStep, scripted_step

INPUTS = STEP_INPUTS


def export_student(policy: LoadedPolicy) -> torch.jit.ScriptModule:
    """The student of ``policy`` as a TorchScript step (``student_step.scripted_step``)
    with its ``meta`` (module docstring)."""
    student = policy.actor
    if not isinstance(student, TwoStreamStudent):
        raise PolicyLoadError(
            f"{policy.path}: not a student policy (a teacher exports with --format onnx)"
        )
    widths = policy.input_widths()
    scripted = scripted_step(student)
    hb, hw = student.hidden_sizes
    meta = {
        "variant": student.variant,
        "inputs": dict(zip(INPUTS, widths, strict=True)),
        "h_belief": hb,
        "h_wrench": hw,
        "source": str(policy.path),
        "iteration": policy.iteration,
    }
    scripted.meta = json.dumps(meta)  # pyright: ignore[reportAttributeAccessIssue]
    return scripted


def save_export(policy: LoadedPolicy, out: Path) -> Path:
    """Export ``policy`` (``export_student``) to ``out``, its ``meta`` as ``meta.json``."""
    scripted = export_student(policy)
    meta = scripted.meta  # pyright: ignore[reportAttributeAccessIssue]
    torch.jit.save(scripted, str(out), _extra_files={"meta.json": meta})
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


STUDENT_OUTPUTS = ("action", "wrench", "h_belief_out", "h_wrench_out")
ONNX_OPSET = 18


def _normaliser(policy: LoadedPolicy, group: str) -> dict | None:
    stats = policy.group_stats(group)
    if stats is None:
        return None
    mean, std = stats
    return {"mean": mean.tolist(), "std": std.tolist()}


def onnx_meta(policy: LoadedPolicy) -> dict:
    """What an ONNX export's ``alma`` metadata holds (module docstring)."""
    base = {"source": str(policy.path), "iteration": policy.iteration}
    student = policy.actor
    if isinstance(student, TwoStreamStudent):
        hb, hw = student.hidden_sizes
        inputs = [
            {"name": g, "width": w, "terms": policy.layout.get(g, []),
             "normaliser": _normaliser(policy, g)}
            for g, w in zip(INPUTS, policy.input_widths(), strict=True)
        ]  # fmt: skip
        inputs += [
            {"name": "h_belief", "width": hb, "shape": [1, "N", hb]},
            {"name": "h_wrench", "width": hw, "shape": [1, "N", hw]},
        ]
        head = {"kind": "student", "variant": student.variant, "inputs": inputs}
        return {**head, "outputs": list(STUDENT_OUTPUTS), "h_belief": hb, "h_wrench": hw, **base}
    groups = [
        {"group": g, "width": sum(w for _, w in policy.layout[g]), "terms": policy.layout[g],
         "normaliser": _normaliser(policy, g)}
        for g in policy.groups
    ]  # fmt: skip
    width = sum(g["width"] for g in groups)
    return {"kind": "teacher", "inputs": [{"name": "obs", "width": width, "groups": groups}],
            "outputs": ["action"], **base}  # fmt: skip


def save_onnx(policy: LoadedPolicy, out: Path) -> Path:
    """Export ``policy`` (a student or the teacher) to ONNX at ``out`` (module docstring)."""
    import onnx
    from torch.export import Dim

    meta = onnx_meta(policy)
    n = Dim("N", min=1, max=65536)
    student = policy.actor
    if isinstance(student, TwoStreamStudent):
        module: torch.nn.Module = StudentStep(student).eval()
        hb, hw = student.hidden_sizes
        widths = policy.input_widths()
        example = (*(torch.zeros(2, w) for w in widths), torch.zeros(1, 2, hb),
                   torch.zeros(1, 2, hw))  # fmt: skip
        names, outputs = [*INPUTS, "h_belief", "h_wrench"], list(STUDENT_OUTPUTS)
        dynamic: tuple = ({0: n}, {0: n}, {0: n}, {1: n}, {1: n})
    else:
        as_jit = getattr(student, "as_jit", None)
        if not callable(as_jit):
            raise PolicyLoadError(f"{policy.path}: this actor has no deterministic export")
        module = cast(torch.nn.Module, as_jit()).eval()
        example = (torch.zeros(2, meta["inputs"][0]["width"]),)
        names, outputs, dynamic = ["obs"], ["action"], ({0: n},)
    import logging
    import warnings

    quiet = logging.getLogger("torch.onnx")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # its notes on skipped torchvision ops
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            module, example, input_names=names, output_names=outputs, dynamo=True,
            dynamic_shapes=dynamic, opset_version=ONNX_OPSET, verbose=False,
        )  # fmt: skip
    quiet.setLevel(level)
    assert program is not None
    model = program.model_proto
    entry = model.metadata_props.add()
    entry.key, entry.value = "alma", json.dumps(meta)
    onnx.save(model, str(out))
    return out


def read_onnx_meta(path: Path) -> dict:
    """The ``alma`` metadata of an ONNX export (module docstring)."""
    import onnx

    try:
        model = onnx.load(str(path), load_external_data=False)
        return json.loads({p.key: p.value for p in model.metadata_props}["alma"])
    except Exception as e:
        raise PolicyLoadError(f"{path}: not an ONNX export of this lab ({e})") from e


@dataclass
class ExportArgs:
    """Export a policy: a student to TorchScript or ONNX, the teacher to ONNX."""

    policy: Path  # a shipped policy directory, a run directory or a checkpoint
    format: Literal["torchscript", "onnx"] = "torchscript"
    out: Path | None = None  # default: policy.ts / policy.onnx next to the checkpoint


def main() -> None:
    args = tyro.cli(ExportArgs)
    try:
        policy = load_policy(args.policy)
        if args.format == "onnx":
            out = save_onnx(policy, args.out or policy.path.parent / "policy.onnx")
        else:
            out = save_export(policy, args.out or policy.path.parent / "policy.ts")
    except PolicyLoadError as e:
        raise SystemExit(str(e)) from None
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
