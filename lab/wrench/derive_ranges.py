"""Envelope of the wrench ALMA's arm configurations exert on the base (for ``ranges.py``).

``python -m lab.wrench.derive_ranges [--samples N]`` prints, per arm configuration and
over all of them, the min/max of ``[Fx, Fy, Fz, Tx, Ty, Tz]`` about the base origin in
the base frame (base fixed and upright, base acceleration ignored, as the MPC's wrench
prediction does), including the arm's base link. Poses are sampled inside the joint
limits with the end-effector above the base top; half of them move with |qd| <= 2 rad/s
and |qdd| <= 10 rad/s^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import tyro

from lab.robot.spatial import cross

ARMS = ("light", "heavy", "long", "wrist", "brick")


def arm_wrench_samples(arm: str, samples: int, rng: np.random.Generator) -> np.ndarray:
    """(M, 6) wrench samples of one configuration (M <= samples after the pose filter)."""
    import pinocchio as pin

    from lab.robot import build_alma
    from lab.robot.conventions import JointLayout
    from lab.robot.pinocchio_model import build_pinocchio

    desc = build_alma(arm)
    assert desc.arm is not None
    model = build_pinocchio(desc)
    data = model.createData()
    L = JointLayout.of(desc)
    jid = model.getJointId(desc.arm.joints[0])
    ee = model.getFrameId(desc.arm.ee_site)
    lo = model.lowerPositionLimit[L.arm_q]
    hi = model.upperPositionLimit[L.arm_q]
    base_link = desc.arm.base_link_inertial
    f_link = np.array([0.0, 0.0, -9.81 * base_link.mass])
    w_link = np.concatenate([f_link, cross(base_link.com, f_link)])
    out = []
    for k in range(samples):
        q = pin.neutral(model)
        v = np.zeros(model.nv)
        a = np.zeros(model.nv)
        q[L.arm_q] = rng.uniform(np.maximum(lo, -np.pi), np.minimum(hi, np.pi))
        if k % 2:
            v[L.arm_v] = rng.uniform(-2.0, 2.0, L.n_arm)
            a[L.arm_v] = rng.uniform(-10.0, 10.0, L.n_arm)
        pin.framesForwardKinematics(model, data, q)
        if data.oMf[ee].translation[2] < 0.05:  # end-effector inside the trunk: skip
            continue
        pin.rnea(model, data, q, v, a)
        f = -data.liMi[jid].act(data.f[jid])  # arm on the trunk, base frame, about origin
        out.append(np.concatenate([f.linear, f.angular]) + w_link)
    return np.array(out)


def envelope(samples: int = 4000, seed: int = 0) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    res = {}
    for arm in ARMS:
        w = arm_wrench_samples(arm, samples, rng)
        res[arm] = (w.min(axis=0), w.max(axis=0))
    lo = np.min([v[0] for v in res.values()], axis=0)
    hi = np.max([v[1] for v in res.values()], axis=0)
    res["all"] = (lo, hi)
    return res


@dataclass
class RangesArgs:
    """Envelope of the wrench ALMA's arm configurations exert on the base (for ``ranges.py``)."""

    samples: int = 4000  # poses sampled per arm configuration
    seed: int = 0


def main() -> None:
    args = tyro.cli(RangesArgs)
    names = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
    print(f"{'config':>8} " + " ".join(f"{n:>17}" for n in names))
    for arm, (lo, hi) in envelope(args.samples, args.seed).items():
        print(f"{arm:>8} " + " ".join(f"[{a:7.1f},{b:7.1f}]" for a, b in zip(lo, hi, strict=True)))


if __name__ == "__main__":
    main()
