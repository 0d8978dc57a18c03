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

from lab.learning.policy import LoadedPolicy, PolicyLoadError, load_policy
from lab.learning.student import TwoStreamStudent, _Gru

INPUTS = ("proprio", "height_scan_noisy", "wrench_noisy")


class StudentStep(torch.nn.Module):
    """``TwoStreamStudent.step`` with tensors in and out (module docstring)."""

    def __init__(self, student: TwoStreamStudent) -> None:
        super().__init__()
        self.student = student
        self.recurrent_wrench = isinstance(student.wrench, _Gru)

    def forward(
        self,
        proprio: torch.Tensor,
        height_scan_noisy: torch.Tensor,
        wrench_noisy: torch.Tensor,
        h_belief: torch.Tensor,
        h_wrench: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        s = self.student
        groups = {"proprio": proprio, "height_scan_noisy": height_scan_noisy}
        if s.has_wrench:
            groups["wrench_noisy"] = wrench_noisy
        out, extras, h_b, h_w = s.step(
            groups, h_belief, h_wrench if self.recurrent_wrench else None
        )
        action = out if s.distribution is None else s.distribution.deterministic_output(out)
        h_w = h_wrench if h_w is None else h_w
        return action, s.decoded_wrench(extras["decoded"]), h_b, h_w


def hidden_sizes(student: TwoStreamStudent) -> tuple[int, int]:
    """(belief hidden, wrench hidden); the wrench one is 1 (a placeholder the step passes
    through) when stream (b) is not recurrent."""
    w = student.wrench.hidden_dim if isinstance(student.wrench, _Gru) else 1
    return student.belief.hidden_dim, w


def input_widths(policy: LoadedPolicy) -> dict[str, int]:
    """The width of each input of ``INPUTS`` in the policy's layout (1: a group the
    policy does not read, a placeholder)."""
    widths = {g: sum(w for _, w in terms) for g, terms in policy.layout.items()}
    return {g: widths.get(g, 1) for g in INPUTS}


def example_inputs(policy: LoadedPolicy, n: int = 1) -> tuple[torch.Tensor, ...]:
    """Zero inputs of the policy's widths for ``n`` robots, hidden states included."""
    student = policy.actor
    assert isinstance(student, TwoStreamStudent)
    hb, hw = hidden_sizes(student)
    obs = [torch.zeros(n, w) for w in input_widths(policy).values()]
    return (*obs, torch.zeros(1, n, hb), torch.zeros(1, n, hw))


def export_student(policy: LoadedPolicy) -> torch.jit.ScriptModule:
    """Trace the student of ``policy`` into a TorchScript step (module docstring)."""
    student = policy.actor
    if not isinstance(student, TwoStreamStudent):
        raise PolicyLoadError(f"{policy.path}: not a student policy (a teacher has no export)")
    step = StudentStep(student).eval()
    with torch.no_grad():
        traced = torch.jit.trace(step, example_inputs(policy), check_trace=False)
    hb, hw = hidden_sizes(student)
    meta = {
        "variant": student.variant,
        "inputs": input_widths(policy),
        "h_belief": hb,
        "h_wrench": hw,
        "source": str(policy.path),
        "iteration": policy.iteration,
    }
    assert isinstance(traced, torch.jit.ScriptModule)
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
