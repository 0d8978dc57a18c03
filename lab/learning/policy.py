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


@dataclass
class LoadedPolicy:
    actor: torch.nn.Module
    groups: list[str]  # observation groups the actor reads
    layout: dict[str, list[tuple[str, int]]]
    config: dict
    path: Path
    iteration: int | None = None  # PPO iterations done when saved (training checkpoints)

    @torch.no_grad()
    def __call__(self, obs: TensorDict) -> torch.Tensor:
        for g in self.groups:
            want = sum(w for _, w in self.layout[g])
            got = obs[g].shape[-1]
            if got != want:
                raise PolicyLoadError(
                    f"observation group {g!r} has width {got}, policy expects {want}"
                )
        return self.actor(obs)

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
        reset = getattr(self.actor, "reset", None)
        if callable(reset):
            reset(dones)


def load_policy(path: str | Path) -> LoadedPolicy:
    """Load ``path`` (a ``.pt`` file or a directory containing one) for inference."""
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
    return LoadedPolicy(actor, list(runner_cfg["obs_groups"][role]), layout, config, p, iteration)
