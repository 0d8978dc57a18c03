"""Ranges of the wrench sequence generator (paper Sec. III-C, eq. 4-5), derived from ALMA.

The paper gives no numbers for ``w_min``, ``w_max``, ``beta`` or the unobserved-disturbance
balls. We derive ``w_min``/``w_max`` from the wrench the arm configurations exert on the
base, computed the way the MPC's wrench prediction does it (Pinocchio RNEA, base fixed and
upright, base acceleration ignored), about the base origin in the base frame, including the
arm's base link: ``python -m lab.wrench.derive_ranges`` samples 4000 poses per
configuration (joints inside their limits, end-effector above the base top; half of them
moving with |qd| <= 2 rad/s, |qdd| <= 10 rad/s^2) and prints the envelope. Measured
envelope over light/heavy/long/wrist/brick (N, Nm):

    Fx [-59, 49]  Fy [-47, 55]  Fz [-140, -55]  Tx [-76, 70]  Ty [-50, 104]  Tz [-30, 32]

The defaults below widen it by ~15 % and always include 0 (bare robot, light loads,
pulling), so the generator covers every configuration; ``tests/test_wrench_ranges.py``
recomputes the envelope and checks the cover.

Layout of the 6-vectors: ``[Fx, Fy, Fz, Tx, Ty, Tz]`` in the WORLD frame, force in N,
torque in Nm, acting at the base's geometric centre.
"""

from __future__ import annotations

#: Lower bound of the observed wrench, world frame, ``[Fx, Fy, Fz] N, [Tx, Ty, Tz] Nm``.
#: Fz reaches -160 N: the heavy arm's weight (10.4 kg) plus its dynamics pull the base down.
DEFAULT_W_MIN: tuple[float, float, float, float, float, float] = (
    -70.0,
    -70.0,
    -160.0,
    -85.0,
    -60.0,
    -35.0,
)

#: Upper bound of the observed wrench, world frame, same layout and units as DEFAULT_W_MIN.
DEFAULT_W_MAX: tuple[float, float, float, float, float, float] = (
    70.0,
    70.0,
    20.0,
    85.0,
    120.0,
    35.0,
)

#: Per-episode ``beta ~ U(beta_lo, beta_hi)`` of eq. 5 (dimensionless, within [0, 1]).
DEFAULT_BETA_RANGE: tuple[float, float] = (0.0, 0.15)

#: Radius (kg) of the ball from which ``v_force`` is drawn: force = -v_force * a_base.
#: Half the heavy arm's mass. The ball is centred at 0, so half the draws act like a
#: negative mass; beyond ~10 % of the robot's 52 kg, together with the one-step delay of
#: the measured acceleration, they shook the base in our tests.
DEFAULT_FORCE_COEFF_RADIUS: float = 5.0

#: Radius (kg m^2) of the ball from which ``v_torque`` is drawn: torque = -v_torque * alpha.
#: Kept well below the base's own roll inertia (~0.6 kg m^2 with the legs): 2 kg m^2 made
#: the negative-inertia draws unstable (roll/pitch rates of 4 rad/s rms at zero action).
DEFAULT_TORQUE_COEFF_RADIUS: float = 0.3

#: Std (N) of the Gaussian noise added to the unobserved force ("cogging" etc.).
DEFAULT_FORCE_NOISE_STD: float = 2.0

#: Std (Nm) of the Gaussian noise added to the unobserved torque.
DEFAULT_TORQUE_NOISE_STD: float = 1.0
