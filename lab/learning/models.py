"""Teacher policy of paper Fig. 7a: privileged groups encoded by separate small MLPs.

``EncodedMLPModel`` is an rsl-rl ``MLPModel`` whose latent is

    [ proprio, enc_scan(height_scan), enc_wrench(wrench), enc_priv(privileged) ]

(each group normalised by the model's running normaliser first), followed by the usual
MLP head and Gaussian action distribution. Groups without an encoder enter the head
unchanged. The class name in a runner config is ``lab.learning.models:EncodedMLPModel``.
"""

from __future__ import annotations

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP
from tensordict import TensorDict


class EncodedMLPModel(MLPModel):
    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        encoders: dict[str, dict] | None = None,
        **kwargs,
    ) -> None:
        self._encoder_cfg = {g: c for g, c in (encoders or {}).items() if g in obs_groups[obs_set]}
        self._group_dims = {g: int(obs[g].shape[-1]) for g in obs_groups[obs_set]}
        super().__init__(obs, obs_groups, obs_set, output_dim, **kwargs)
        self.encoders = torch.nn.ModuleDict(
            {g: self._encoder(self._group_dims[g], c) for g, c in self._encoder_cfg.items()}
        )

    @staticmethod
    def _encoder(dim: int, c: dict) -> MLP:
        act = c.get("activation", "elu")
        return MLP(dim, c["out"], c.get("hidden", [64]), act, last_activation=act)

    def _get_latent_dim(self) -> int:
        return sum(
            self._encoder_cfg[g]["out"] if g in self._encoder_cfg else d
            for g, d in self._group_dims.items()
        )

    def get_latent(self, obs: TensorDict, masks=None, hidden_state=None) -> torch.Tensor:
        x = torch.cat([obs[g] for g in self.obs_groups], dim=-1)
        x = self.obs_normalizer(x)
        parts, start = [], 0
        for g in self.obs_groups:
            d = self._group_dims[g]
            chunk = x[..., start : start + d]
            start += d
            parts.append(self.encoders[g](chunk) if g in self._encoder_cfg else chunk)
        return torch.cat(parts, dim=-1)

    def as_jit(self) -> torch.nn.Module:
        return _JitEncoded(self)


class _JitEncoded(torch.nn.Module):
    """Deterministic export: concatenated groups in, actions out."""

    def __init__(self, model: EncodedMLPModel) -> None:
        super().__init__()
        import copy

        self.obs_normalizer = copy.deepcopy(model.obs_normalizer)
        self.encoders = copy.deepcopy(model.encoders)
        self.mlp = copy.deepcopy(model.mlp)
        self.groups = list(model.obs_groups)
        self.dims = [model._group_dims[g] for g in self.groups]
        self.encoded = [g in model._encoder_cfg for g in self.groups]
        assert model.distribution is not None
        self.out = model.distribution.as_deterministic_output_module()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.obs_normalizer(x)
        parts = []
        start = 0
        for g, d, e in zip(self.groups, self.dims, self.encoded, strict=True):
            chunk = x[..., start : start + d]
            start += d
            parts.append(self.encoders[g](chunk) if e else chunk)
        return self.out(self.mlp(torch.cat(parts, dim=-1)))
