"""``StudentStep``: one deterministic step of a ``TwoStreamStudent`` with tensors in and
out and its recurrent state passed explicitly, written so that ``torch.jit.script``
compiles it (the TorchScript export) and ``torch.onnx.export`` exports it::

    action, wrench, h_belief, h_wrench = step(proprio, height_scan_noisy,
                                              wrench_noisy, h_belief, h_wrench)

With ``n(.)`` each group's observation normaliser, the step computes

    o_b, h_belief' = GRU_b([n(proprio), n(scan)], h_belief),  b = head_b(o_b)
    e_scan, e_priv = b[:24], b[24:40]
    e_w = head_w(GRU_w([n(wrench)[cols], n(proprio)], h_wrench))   (recurrent stream b)
        = MLP_w([n(wrench)[cols], n(proprio)])                      (current_prediction)
        = b[40:56]                                                  (no_wrench)
    action = MLP([n(proprio), e_scan, e_w, e_priv])
    wrench = decoder(o_b)[offset : offset + 6] * WRENCH_SCALE

``action`` (N, 16) is the mean of the action distribution, ``wrench`` (N, 6) the decoded
current external wrench on the base (N, Nm; base frame). A variant without a recurrent
wrench stream passes ``h_wrench`` through unchanged; one without a wrench stream ignores
``wrench_noisy``. The step shares the student's modules (no copy of the weights).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

import torch

from lab.learning.student import E_PRIV, E_SCAN, E_WRENCH, _Gru

if TYPE_CHECKING:
    from lab.learning.student import TwoStreamStudent

NO_WRENCH, RECURRENT, FEEDFORWARD = 0, 1, 2  # how stream (b) is made


class StudentStep(torch.nn.Module):
    """The step of the module doc for ``student``."""

    __constants__ = ("mode", "decoder_offset", "i_priv", "i_wrench", "i_end")

    def __init__(self, student: TwoStreamStudent) -> None:
        super().__init__()
        s = student
        dist = s.distribution
        if dist is not None and type(dist).__name__ != "GaussianDistribution":
            raise ValueError(f"a step takes a Gaussian action head's mean, not {type(dist)}")
        self.norm_p = s.norms["proprio"]
        self.norm_s = s.norms["height_scan_noisy"]
        self.norm_w = s.norms["wrench_noisy"] if s.has_wrench else torch.nn.Identity()
        self.belief = s.belief.gru
        self.belief_head = s.belief_head
        # unused placeholders keep every branch compilable
        self.wrench_gru = torch.nn.GRU(1, 1)
        self.wrench_head: torch.nn.Module = torch.nn.Identity()
        self.wrench_mlp: torch.nn.Module = torch.nn.Identity()
        cols = torch.zeros(0, dtype=torch.long)
        if s.wrench is None:
            self.mode = NO_WRENCH
        elif isinstance(s.wrench, _Gru):
            self.mode = RECURRENT
            self.wrench_gru, self.wrench_head = s.wrench.gru, s.wrench_head
            cols = s._wrench_cols
        else:
            self.mode = FEEDFORWARD
            self.wrench_mlp, cols = s.wrench, s._wrench_cols
        self.register_buffer("wrench_cols", cols.clone().long(), persistent=False)
        self.mlp = s.mlp
        self.decoder = s.decoder
        self.decoder_offset = int(s.decoder_wrench_offset)
        self.i_priv, self.i_wrench = E_SCAN, E_SCAN + E_PRIV  # b = [e_scan, e_priv, e_w]
        self.i_end = E_SCAN + E_PRIV + E_WRENCH
        scale = cast(torch.Tensor, s._wrench_scale)
        self.register_buffer("wrench_scale", scale.clone(), persistent=False)

    def forward(
        self,
        proprio: torch.Tensor,
        height_scan_noisy: torch.Tensor,
        wrench_noisy: torch.Tensor,
        h_belief: torch.Tensor,
        h_wrench: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        p = self.norm_p(proprio)
        scan = self.norm_s(height_scan_noisy)
        o_b, h_b = self.belief(torch.cat([p, scan], dim=-1).unsqueeze(0), h_belief)
        hb = o_b[0]
        b = self.belief_head(hb)
        e_scan = b[:, : self.i_priv]
        e_priv = b[:, self.i_priv : self.i_wrench]
        h_w = h_wrench
        if self.mode == 0:  # NO_WRENCH
            e_w = b[:, self.i_wrench : self.i_end]
        else:
            w = self.norm_w(wrench_noisy).index_select(-1, self.wrench_cols)
            w_in = torch.cat([w, p], dim=-1)
            if self.mode == 1:  # RECURRENT
                o_w, h_w = self.wrench_gru(w_in.unsqueeze(0), h_wrench)
                e_w = self.wrench_head(o_w[0])
            else:
                e_w = self.wrench_mlp(w_in)
        action = self.mlp(torch.cat([p, e_scan, e_w, e_priv], dim=-1))
        decoded = self.decoder(hb)
        o = self.decoder_offset
        return action, decoded[:, o : o + 6] * self.wrench_scale, h_b, h_w


def scripted_step(student: TwoStreamStudent) -> torch.jit.ScriptModule:
    """``student``'s ``StudentStep`` compiled to TorchScript (``torch.jit.script``: no
    tracing, any batch size)."""
    scripted = torch.jit.script(StudentStep(student).eval())
    assert isinstance(scripted, torch.jit.ScriptModule)
    return scripted
