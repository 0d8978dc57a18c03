"""Student policy of paper Fig. 7b: two recurrent streams, an action head shaped like the
teacher's, and a decoder of the privileged state.

Streams (inputs are the model's running-normalised observation groups):

- **belief** (a): a GRU over ``[proprio, height_scan_noisy]`` whose output MLP gives the
  exteroceptive embedding ``e_ext = [e_scan (24), e_priv (16)]``, regressed onto the
  teacher's scan and privileged encodings; its hidden state also feeds the **decoder**,
  an MLP that reconstructs the privileged state, the clean height scan, the current
  external wrench on the base and the magnitudes |v_force|, |v_torque| of the unobserved
  disturbance (``decoder_targets``). The decoder reads stream (a) only, so the wrench it
  decodes comes from proprioception and perception alone.
- **wrench** (b): a GRU over ``[wrench_noisy, proprio]`` whose output MLP gives the wrench
  embedding ``e_w (16)``, regressed onto the teacher's wrench encoding.

The head is an MLP of the teacher's sizes over ``[proprio, e_scan, e_w, e_priv]`` (the
teacher's latent order), so it can start from the teacher's head.

Variants (``VARIANTS``): ``ours`` (the above); ``current_prediction`` (stream (b) a 2-layer
MLP, no history of predictions); ``instantaneous`` (stream (b) sees only w(t+0) of the
five horizons, plus command and twist); ``no_wrench`` (no stream (b): the belief stream
also outputs ``e_w``); ``no_unobserved`` (``ours``, distilled without the base-acceleration
induced unobserved wrench: an env setting, not a model one).
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import Literal, cast

import torch
from rsl_rl.modules import MLP, EmpiricalNormalization
from rsl_rl.utils import resolve_callable
from tensordict import TensorDict

from lab.envs.locomotion.observations import WRENCH_SCALE
from lab.learning.models import EncodedMLPModel
from lab.learning.teacher import SAVE_INTERVAL, STEPS_PER_ENV
from lab.learning.variants import VARIANTS

E_SCAN, E_WRENCH, E_PRIV = 24, 16, 16  # the teacher's encoder widths
WRENCH_PRED_WIDTH = 30  # 5 horizons x 6 in the wrench groups, then command and twist


def student_groups(variant: str) -> list[str]:
    """Observation groups a student variant reads."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown student variant {variant!r}; valid: {list(VARIANTS)}")
    base = ["proprio", "height_scan_noisy"]
    return base if variant == "no_wrench" else [*base, "wrench_noisy"]


class _Gru(torch.nn.Module):
    """One GRU layer stepped once per call, with its hidden state kept here."""

    def __init__(self, dim_in: int, hidden: int) -> None:
        super().__init__()
        self.gru = torch.nn.GRU(dim_in, hidden)
        self.hidden_dim = hidden
        self.h: torch.Tensor | None = None  # (1, N, hidden)

    def state(self, x: torch.Tensor) -> torch.Tensor:
        """The kept hidden state, zeros when there is none for a batch of ``x``'s size."""
        if self.h is None or self.h.shape[1] != x.shape[0]:
            return x.new_zeros(1, x.shape[0], self.hidden_dim)
        return self.h

    def step(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step from hidden state ``h`` (1, N, hidden): (output (N, hidden), new state)."""
        out, h = self.gru(x.unsqueeze(0), h)
        return out[0], h

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out, self.h = self.step(x, self.state(x))
        return out


class TwoStreamStudent(torch.nn.Module):
    """The student (module docstring), with rsl-rl's model interface (``forward``,
    ``reset``, hidden-state handling, ``update_normalization``, a Gaussian output)."""

    is_recurrent = True

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        variant: str = "ours",
        hidden_dims: tuple[int, ...] | list[int] = (256, 128, 64),
        activation: str = "elu",
        belief_hidden: int = 128,
        wrench_hidden: int = 64,
        decoder_dims: tuple[int, ...] | list[int] = (128,),
        decoder_width: int = 0,
        obs_normalization: bool = True,
        distribution_cfg: dict | None = None,
    ) -> None:
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"unknown student variant {variant!r}; valid: {list(VARIANTS)}")
        self.variant = variant
        self.obs_groups = list(obs_groups[obs_set])
        self.dims = {g: int(obs[g].shape[-1]) for g in self.obs_groups}
        self.norms = torch.nn.ModuleDict(
            {
                g: EmpiricalNormalization(d) if obs_normalization else torch.nn.Identity()
                for g, d in self.dims.items()
            }
        )
        p, s = self.dims["proprio"], self.dims["height_scan_noisy"]
        self.has_wrench = "wrench_noisy" in self.dims
        self.belief = _Gru(p + s, belief_hidden)
        belief_out = E_SCAN + E_PRIV + (0 if self.has_wrench else E_WRENCH)
        self.belief_head = MLP(belief_hidden, belief_out, [64], activation)
        # decoder output: [privileged, clean scan, external wrench / scale, |v_f|, |v_t|]
        self.decoder_wrench_offset = int(obs["privileged"].shape[-1] + obs["height_scan"].shape[-1])
        if decoder_width <= 0:
            decoder_width = int(obs["decoder_targets"].shape[-1]) + self.decoder_wrench_offset
        self.register_buffer(
            "_wrench_scale",
            torch.tensor(WRENCH_SCALE, dtype=torch.float32),
            persistent=False,
        )
        self.decoder = MLP(belief_hidden, decoder_width, list(decoder_dims), activation)
        self.wrench: torch.nn.Module | None = None
        if self.has_wrench:
            w = self.dims["wrench_noisy"]
            self._wrench_cols = torch.arange(w)
            if variant == "instantaneous":  # w(t+0) and the command / twist columns
                keep = [*range(6), *range(WRENCH_PRED_WIDTH, w)]
                self._wrench_cols = torch.tensor(keep)
            w_in = int(self._wrench_cols.numel()) + p
            if variant == "current_prediction":
                self.wrench = MLP(w_in, E_WRENCH, [64, 64], activation)
            else:
                self.wrench = _Gru(w_in, wrench_hidden)
                self.wrench_head = MLP(wrench_hidden, E_WRENCH, [64], activation)
        self.mlp = MLP(p + E_SCAN + E_WRENCH + E_PRIV, output_dim, list(hidden_dims), activation)
        self.distribution = None
        if distribution_cfg is not None:
            cfg = dict(distribution_cfg)
            cls = resolve_callable(cfg.pop("class_name"))
            self.distribution = cls(output_dim, **cfg)
        self.last: dict[str, torch.Tensor] = {}  # embeddings and decoder output of the last step

    # -- one step ---------------------------------------------------------------------
    def step(
        self,
        groups: dict[str, torch.Tensor],
        h_belief: torch.Tensor,
        h_wrench: torch.Tensor | None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor, torch.Tensor | None]:
        """One recurrent step from explicit hidden states (``h_wrench`` None when stream
        (b) is not recurrent): the head's output, the extras ``e_scan``, ``e_w``,
        ``e_priv`` (embeddings) and ``decoded`` (decoder output), and the new states."""
        x = {g: self.norms[g](groups[g]) for g in self.obs_groups}
        hb, h_belief = self.belief.step(
            torch.cat([x["proprio"], x["height_scan_noisy"]], dim=-1), h_belief
        )
        b = self.belief_head(hb)
        e_scan, e_priv = b[..., :E_SCAN], b[..., E_SCAN : E_SCAN + E_PRIV]
        if self.wrench is not None:
            w_in = torch.cat([x["wrench_noisy"][..., self._wrench_cols], x["proprio"]], dim=-1)
            if isinstance(self.wrench, _Gru):
                assert h_wrench is not None
                hw, h_wrench = self.wrench.step(w_in, h_wrench)
                e_w = self.wrench_head(hw)
            else:
                e_w = self.wrench(w_in)
        else:
            e_w = b[..., E_SCAN + E_PRIV :]
        out = self.mlp(torch.cat([x["proprio"], e_scan, e_w, e_priv], dim=-1))
        extras = {"e_scan": e_scan, "e_w": e_w, "e_priv": e_priv, "decoded": self.decoder(hb)}
        return out, extras, h_belief, h_wrench

    def core(self, obs: TensorDict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``step`` from the kept hidden states, which it advances."""
        x = obs[self.obs_groups[0]]
        h_w = self.wrench.state(x) if isinstance(self.wrench, _Gru) else None
        groups = {g: obs[g] for g in self.obs_groups}
        out, extras, self.belief.h, h_w = self.step(groups, self.belief.state(x), h_w)
        if isinstance(self.wrench, _Gru):
            self.wrench.h = h_w
        return out, extras

    def decoded_wrench(self, decoded: torch.Tensor) -> torch.Tensor:
        """The current external wrench on the base (N, N, N, Nm, Nm, Nm; base frame) in
        the decoder output ``decoded`` (..., decoder width): its slice after the
        privileged state and the scan (the ``external_wrench`` term: the wrench over
        ``WRENCH_SCALE``, 100 N and 50 Nm), times ``WRENCH_SCALE``."""
        o = self.decoder_wrench_offset
        scale = cast(torch.Tensor, self._wrench_scale)
        return decoded[..., o : o + 6] * scale

    def forward(
        self,
        obs: TensorDict,
        masks: torch.Tensor | None = None,
        hidden_state=None,
        stochastic_output: bool = False,
    ) -> torch.Tensor:
        out, self.last = self.core(obs)
        if self.distribution is None:
            return out
        if stochastic_output:
            self.distribution.update(out)
            return self.distribution.sample()
        return self.distribution.deterministic_output(out)

    @property
    def output_std(self) -> torch.Tensor:
        assert self.distribution is not None
        return self.distribution.std

    # -- inference export ---------------------------------------------------------------
    @property
    def hidden_sizes(self) -> tuple[int, int]:
        """(belief hidden, wrench hidden); the wrench one is 1 (a placeholder the step
        passes through) when stream (b) is not recurrent."""
        w = self.wrench.hidden_dim if isinstance(self.wrench, _Gru) else 1
        return self.belief.hidden_dim, w

    # -- recurrent state ----------------------------------------------------------------
    def _grus(self) -> list[_Gru]:
        return [m for m in (self.belief, self.wrench) if isinstance(m, _Gru)]

    def get_hidden_state(self):
        return tuple(g.h for g in self._grus())

    def reset(self, dones: torch.Tensor | None = None, hidden_state=None) -> None:
        grus = self._grus()
        if dones is None:
            states = hidden_state if hidden_state is not None else (None,) * len(grus)
            for g, h in zip(grus, states, strict=True):
                g.h = None if h is None else h.clone()
            return
        for g in grus:
            if g.h is not None:
                g.h[:, dones.bool()] = 0.0

    def detach_hidden_state(self, dones: torch.Tensor | None = None) -> None:
        for g in self._grus():
            if g.h is None:
                continue
            if dones is None:
                g.h = g.h.detach()
            else:
                g.h = g.h.clone()
                g.h[:, dones.bool()] = g.h[:, dones.bool()].detach()

    def update_normalization(self, obs: TensorDict) -> None:
        for g in self.obs_groups:
            norm = self.norms[g]
            if isinstance(norm, EmpiricalNormalization):
                norm.update(obs[g])

    # -- from the teacher ---------------------------------------------------------------
    def init_from_teacher(self, teacher: EncodedMLPModel) -> None:
        """Start the head from the teacher's MLP (same sizes, same latent order) and the
        proprioceptive normaliser from the teacher's statistics of that group."""
        self.mlp.load_state_dict(teacher.mlp.state_dict())
        t_norm = teacher.obs_normalizer
        s_norm = self.norms["proprio"]
        if isinstance(t_norm, EmpiricalNormalization) and isinstance(
            s_norm, EmpiricalNormalization
        ):
            p = self.dims["proprio"]
            start = 0
            for g in teacher.obs_groups:
                if g == "proprio":
                    break
                start += teacher._group_dims[g]
            for name in ("_mean", "_var", "_std"):
                src: torch.Tensor = getattr(t_norm, name)
                dst: torch.Tensor = getattr(s_norm, name)
                dst.copy_(src[:, start : start + p])
            count: torch.Tensor = s_norm.count
            count.copy_(t_norm.count)

    def as_jit(self) -> torch.nn.Module:
        return copy.deepcopy(self)


@dataclass
class DistillConfig:
    """The distillation's settings (the runner's ``algorithm``): epochs per iteration, the
    truncated-backpropagation length through the recurrent streams, the optimiser and
    the weights of the embedding and decoder losses beside the action loss."""

    num_learning_epochs: int = 1
    gradient_length: int = 12
    learning_rate: float = 5e-4
    max_grad_norm: float = 1.0
    loss_type: Literal["mse", "huber"] = "mse"
    optimizer: Literal["adam", "adamw", "sgd", "rmsprop"] = "adam"
    embedding_coef: float = 1.0
    decoder_coef: float = 0.5

    def __post_init__(self) -> None:
        if self.num_learning_epochs < 1 or self.gradient_length < 1:
            raise ValueError("distill: num_learning_epochs and gradient_length must be >= 1")
        if not (self.learning_rate > 0.0 and self.max_grad_norm > 0.0):
            raise ValueError("distill: learning_rate and max_grad_norm must be > 0")
        if not (self.embedding_coef >= 0.0 and self.decoder_coef >= 0.0):
            raise ValueError("distill: embedding_coef and decoder_coef must be >= 0")


def student_train_cfg(
    variant: str,
    teacher_runner_cfg: dict,
    num_steps_per_env: int = STEPS_PER_ENV,
    save_interval: int = SAVE_INTERVAL,
    distill: DistillConfig | None = None,
) -> dict:
    """rsl-rl ``DistillationRunner`` config: the student ``variant`` distilled from a PPO
    teacher whose runner config (``config.json``'s ``runner``) is ``teacher_runner_cfg``.
    The student's action noise (the DAgger rollouts' exploration) is fixed at 0.05."""
    actor = dict(teacher_runner_cfg["actor"])
    return {
        "num_steps_per_env": num_steps_per_env,
        "save_interval": save_interval,
        "obs_groups": {
            "student": student_groups(variant),
            "teacher": list(teacher_runner_cfg["obs_groups"]["actor"]),
        },
        "student": {
            "class_name": "lab.learning.student:TwoStreamStudent",
            "variant": variant,
            "hidden_dims": list(actor.get("hidden_dims", (256, 128, 64))),
            "activation": actor.get("activation", "elu"),
            "obs_normalization": True,
            "distribution_cfg": {
                "class_name": "rsl_rl.modules.distribution:GaussianDistribution",
                "init_std": 0.05,
                "std_type": "scalar",
                "learn_std": False,
            },
        },
        "teacher": actor,
        "algorithm": {
            "class_name": "lab.learning.distillation:StudentDistillation",
            **dataclasses.asdict(distill or DistillConfig()),
        },
        "check_for_nan": True,
    }
