"""ALMA Lab: learning-based locomotion + model-based manipulation (Ma et al., RA-L 2022).

Importing ``lab`` is cheap on purpose: subpackages pull in MuJoCo, Pinocchio, CasADi or
torch only when they are imported themselves.

Subpackages:
    lab.robot    the one ALMA description -> MuJoCo model, Pinocchio model, CasADi FK
    lab.terrain  seeded heightfield terrains (flat, rough, steps, stairs) + height lookup
    lab.wrench   the wrench sequence generator of paper Sec. III-C (eq. 4-5)
"""

__version__ = "0.1.0"
