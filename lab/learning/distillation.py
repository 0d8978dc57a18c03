"""DAgger distillation of the two-stream student (paper eq. 9-10) on rsl-rl's ``Distillation``.

The student acts (rsl-rl's ``Distillation.act``: student actions, the teacher's labels
stored beside them); ``update`` replaces the action-only loss by

    L = L_action + c_emb L_embedding + c_dec L_decoder
    L_action    = |a_student - a_teacher|^2                          (mean over dims)
    L_embedding = |[e_scan, e_w, e_priv] - teacher encodings|^2
    L_decoder   = L_privileged + L_scan + L_w1 + L_w2

with the decoder's privileged and scan targets in the teacher's normalised units and the
external-wrench (L_w1) and unobserved-disturbance magnitude (L_w2) targets in the env's
observation scaling (``decoder_targets``: the wrench over 100 N / 50 Nm per component,
|v_force| / 10 N, |v_torque| / 2 Nm), all of order 1. The loss is summed over
``gradient_length`` steps of truncated back-propagation through time, as rsl-rl does,
and divided by it. ``update`` returns each term for the log.
"""

from __future__ import annotations

from typing import cast

import torch
from rsl_rl.algorithms import Distillation

from lab.learning.models import EncodedMLPModel
from lab.learning.student import TwoStreamStudent


class StudentDistillation(Distillation):
    """``Distillation`` with the embedding and decoder losses (module docstring)."""

    def __init__(
        self,
        *args,
        embedding_coef: float = 1.0,
        decoder_coef: float = 1.0,
        **kwargs,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.embedding_coef, self.decoder_coef = embedding_coef, decoder_coef

    # -- targets -----------------------------------------------------------------------
    def _teacher_parts(self, obs) -> dict[str, torch.Tensor]:
        """The teacher's encodings of its groups and its normalised raw groups."""
        t = cast(EncodedMLPModel, self.teacher)
        x = t.obs_normalizer(torch.cat([obs[g] for g in t.obs_groups], dim=-1))
        out, start = {}, 0
        for g in t.obs_groups:
            d = t._group_dims[g]
            chunk = x[..., start : start + d]
            start += d
            out[g] = chunk
            if g in t._encoder_cfg:
                out[f"enc_{g}"] = t.encoders[g](chunk)
        return out

    def _losses(self, obs, student_out, extras, teacher_actions) -> dict[str, torch.Tensor]:
        mse = torch.nn.functional.mse_loss
        student = cast(TwoStreamStudent, self.student)
        actions = student_out
        if student.distribution is not None:
            actions = student.distribution.deterministic_output(student_out)
        with torch.no_grad():
            tp = self._teacher_parts(obs)
        emb_s = [extras["e_scan"], extras["e_priv"]]
        emb_t = [tp["enc_height_scan"], tp["enc_privileged"]]
        if "enc_wrench" in tp:  # a teacher without o_w has no wrench encoding to match
            emb_s.append(extras["e_w"])
            emb_t.append(tp["enc_wrench"])
        dec = extras["decoded"]
        n_priv = tp["privileged"].shape[-1]
        n_scan = tp["height_scan"].shape[-1]
        targets = obs["decoder_targets"]
        ext, unobs = targets[..., 0:6], targets[..., 6:]
        o = 0
        parts = {}
        for name, tgt in (("privileged", tp["privileged"]), ("scan", tp["height_scan"]),
                          ("wrench", ext), ("unobserved", unobs)):  # fmt: skip
            parts[name] = mse(dec[..., o : o + tgt.shape[-1]], tgt)
            o += tgt.shape[-1]
        assert o == n_priv + n_scan + targets.shape[-1]
        return {
            "action": mse(actions, teacher_actions),
            "embedding": mse(torch.cat(emb_s, dim=-1), torch.cat(emb_t, dim=-1)),
            "decoder": sum(parts.values(), torch.zeros(())),
            **{f"decoder_{k}": v for k, v in parts.items()},
        }

    # -- update ------------------------------------------------------------------------
    def update(self) -> dict[str, float]:
        sums: dict[str, float] = {}
        cnt = 0
        loss = torch.zeros(())
        student = cast(TwoStreamStudent, self.student)
        for _ in range(self.num_learning_epochs):
            self.student.reset(hidden_state=self.last_hidden_states[0])
            self.student.detach_hidden_state()
            for batch in self.storage.generator():
                out, extras = student.core(batch.observations)
                terms = self._losses(batch.observations, out, extras, batch.privileged_actions)
                total = (
                    terms["action"]
                    + self.embedding_coef * terms["embedding"]
                    + self.decoder_coef * terms["decoder"]
                )
                loss = loss + total
                for k, v in terms.items():
                    sums[k] = sums.get(k, 0.0) + float(v.item())
                cnt += 1
                if cnt % self.gradient_length == 0:
                    self.optimizer.zero_grad()
                    (loss / self.gradient_length).backward()
                    if self.is_multi_gpu:
                        self.reduce_parameters()
                    if self.max_grad_norm:
                        torch.nn.utils.clip_grad_norm_(
                            self.student.parameters(), self.max_grad_norm
                        )
                    self.optimizer.step()
                    self.student.detach_hidden_state()
                    loss = torch.zeros(())
                assert batch.dones is not None
                dones = batch.dones.view(-1)
                self.student.reset(dones)
                self.student.detach_hidden_state(dones)
        self.last_hidden_states = (self.student.get_hidden_state(), None)
        self.student.detach_hidden_state()
        self.student.update_normalization(self.storage.observations.flatten(0, 1))
        self.storage.clear()
        return {k: v / max(cnt, 1) for k, v in sums.items()}
