"""Load a trained locomotion policy for inference (no trainer, no env needed).

A checkpoint directory holds ``latest.pt`` (rsl-rl state dicts) or a shipped
``policy.pt``, next to ``config.json`` with the runner config and the observation layout
(group -> [(term, width)]). ``load_policy`` rebuilds the actor from those and checks that
the observations it is later fed have the recorded layout.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from rsl_rl.utils import resolve_callable
from tensordict import TensorDict


class PolicyLoadError(ValueError):
    """A checkpoint that cannot be used, with the reason."""


STEP_INPUTS = ("proprio", "height_scan_noisy", "wrench_noisy")  # a student step's groups


@dataclass
class LoadedPolicy:
    actor: torch.nn.Module
    groups: list[str]  # observation groups the actor reads
    layout: dict[str, list[tuple[str, int]]]
    config: dict
    path: Path
    iteration: int | None = None  # PPO iterations done when saved (training checkpoints)
    # a student's acting goes through its TorchScript step (``ScriptedStudent``)
    scripted: ScriptedStudent | None = None
    # the wrench observation a deployment feeds: "prediction" (the MPC's) or "decoded"
    # (a student's own decoded current external wrench at every horizon)
    wrench_input: str = "prediction"

    @torch.no_grad()
    def __call__(self, obs: TensorDict) -> torch.Tensor:
        for g in self.groups:
            want = sum(w for _, w in self.layout[g])
            got = obs[g].shape[-1]
            if got != want:
                raise PolicyLoadError(
                    f"observation group {g!r} has width {got}, policy expects {want}"
                )
        if self.scripted is not None:
            return self.scripted(obs)
        return self.actor(obs)

    def input_widths(self) -> tuple[int, int, int]:
        """The widths of a student step's inputs ``STEP_INPUTS`` in this policy's layout
        (1 for a group the policy does not read: a placeholder)."""
        widths = {g: sum(w for _, w in terms) for g, terms in self.layout.items()}
        a, b, c = (widths.get(g, 1) for g in STEP_INPUTS)
        return a, b, c

    @property
    def is_student(self) -> bool:
        return self.scripted is not None

    def decoded_wrench(self) -> torch.Tensor | None:
        """A student's decoded current external wrench on the base at its last step
        (N, 6; N, Nm; base frame), None for a teacher or before the first step."""
        return None if self.scripted is None else self.scripted.wrench

    def group_stats(self, group: str) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Running (mean, std) of the actor's normaliser for ``group``'s columns, or None
        when the actor does not read the group or has no normaliser (paper Sec. IV-H:
        occluded inputs are replaced by samples of these statistics). A teacher has one
        normaliser over its concatenated groups, a student one per group (``norms``)."""
        if group not in self.groups:
            return None
        per_group = getattr(self.actor, "norms", None)
        if isinstance(per_group, torch.nn.ModuleDict):
            n = per_group[group] if group in per_group else None
            mean, std = getattr(n, "_mean", None), getattr(n, "_std", None)
            if not (isinstance(mean, torch.Tensor) and isinstance(std, torch.Tensor)):
                return None
            return mean[0].clone(), std[0].clone()
        norm = getattr(self.actor, "obs_normalizer", None)
        if norm is None or not hasattr(norm, "_mean"):
            return None
        start = 0
        for g in self.groups:
            width = sum(w for _, w in self.layout[g])
            if g == group:
                sl = slice(start, start + width)
                return norm._mean[0, sl].clone(), norm._std[0, sl].clone()
            start += width
        return None

    def reset(self, dones: torch.Tensor | None = None) -> None:
        """Zero the recurrent state (of the robots where ``dones`` is set, or all): the
        scripted step's when a student acts through it, else the module's."""
        if self.scripted is not None:
            self.scripted.reset(dones)
            return
        reset = getattr(self.actor, "reset", None)
        if callable(reset):
            reset(dones)


class ScriptedStudent:
    """A student acting through its frozen TorchScript step (``lab.learning.export``),
    with the recurrent state kept here per robot: faster per call than the training
    module, and the same numbers (``lab.bench.student`` times both)."""

    def __init__(self, step: torch.jit.ScriptModule, hidden: tuple[int, int]) -> None:
        self.step = step
        self.hidden = hidden
        self.h: tuple[torch.Tensor, torch.Tensor] | None = None
        self.wrench: torch.Tensor | None = None

    def __call__(self, obs: TensorDict) -> torch.Tensor:
        p = obs["proprio"]
        n = p.shape[0]
        if self.h is None or self.h[0].shape[1] != n:
            self.h = (p.new_zeros(1, n, self.hidden[0]), p.new_zeros(1, n, self.hidden[1]))
        w = obs["wrench_noisy"] if "wrench_noisy" in obs.keys() else p
        action, self.wrench, hb, hw = self.step(p, obs["height_scan_noisy"], w, *self.h)
        self.h = (hb, hw)
        return action

    def reset(self, dones: torch.Tensor | None = None) -> None:
        if dones is None or self.h is None:
            self.h, self.wrench = None, None
            return
        d = dones.bool().view(-1)
        self.h = (self.h[0].clone(), self.h[1].clone())
        for h in self.h:
            h[:, d] = 0.0


WRENCH_INPUTS = ("prediction", "decoded")


def script_student(policy: LoadedPolicy) -> ScriptedStudent:
    """The student of ``policy`` compiled to TorchScript, frozen and optimised for inference."""
    import warnings

    from lab.learning.student import TwoStreamStudent
    from lab.learning.student_step import scripted_step

    student = policy.actor
    if not isinstance(student, TwoStreamStudent):
        raise PolicyLoadError(f"{policy.path}: not a student policy")
    with warnings.catch_warnings():  # freeze is deprecated in favour of torch.compile
        warnings.simplefilter("ignore", DeprecationWarning)
        step = torch.jit.optimize_for_inference(torch.jit.freeze(scripted_step(student)))
    return ScriptedStudent(step, student.hidden_sizes)


def load_policy(path: str | Path, wrench_input: str = "prediction") -> LoadedPolicy:
    """Load ``path`` (a ``.pt`` file or a directory containing one) for inference, to be
    deployed with ``wrench_input`` (``LoadedPolicy.wrench_input``; ``"decoded"`` needs a
    student with a wrench stream)."""
    if wrench_input not in WRENCH_INPUTS:
        raise PolicyLoadError(f"wrench input {wrench_input!r}; valid: {list(WRENCH_INPUTS)}")
    p = Path(path)
    if p.is_dir():
        cands = [p / "policy.pt", p / "latest.pt"]
        found = [c for c in cands if c.is_file()]
        if not found:
            raise PolicyLoadError(f"{p}: no policy.pt or latest.pt in this directory")
        p = found[0]
    if not p.is_file():
        raise PolicyLoadError(f"{p}: no such checkpoint file")
    cfg_path = p.parent / "config.json"
    if not cfg_path.is_file():
        raise PolicyLoadError(f"{p}: config.json (runner config + observation layout) is missing")
    try:
        config = json.loads(cfg_path.read_text())
        runner_cfg = config["runner"]
        # a PPO run's policy is its "actor"; a distillation run's is its "student"
        role = "student" if "student" in runner_cfg else "actor"
        layout = {
            g: [(t, int(w)) for t, w in terms] for g, terms in config["observation_layout"].items()
        }
    except (KeyError, ValueError, TypeError) as e:
        raise PolicyLoadError(f"{cfg_path}: unreadable config ({e})") from e
    try:
        state = torch.load(p, weights_only=False, map_location="cpu")
        actor_state = state[f"{role}_state_dict"]
    except Exception as e:
        raise PolicyLoadError(f"{p}: not a readable checkpoint ({type(e).__name__}: {e})") from e
    obs = TensorDict(
        {g: torch.zeros(1, sum(w for _, w in terms)) for g, terms in layout.items()},
        batch_size=[1],
    )
    actor_cfg = dict(runner_cfg[role])
    cls = resolve_callable(actor_cfg.pop("class_name"))
    actor = cls(obs, runner_cfg["obs_groups"], role, 16, **actor_cfg)
    try:
        actor.load_state_dict(actor_state, strict=True)
    except RuntimeError as e:
        raise PolicyLoadError(f"{p}: weights do not match the recorded config ({e})") from e
    actor.eval()
    it = state.get("iter") if isinstance(state, dict) else None
    iteration = int(it) + 1 if isinstance(it, int) else None
    policy = LoadedPolicy(actor, list(runner_cfg["obs_groups"][role]), layout, config, p, iteration)
    if role == "student":
        policy.scripted = script_student(policy)
    if wrench_input == "decoded" and "wrench_noisy" not in policy.groups:
        raise PolicyLoadError(
            f"{p}: the decoded-wrench deployment needs a student that reads wrench_noisy"
        )
    policy.wrench_input = wrench_input
    return policy
