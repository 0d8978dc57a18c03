"""ALMA Lab: learning-based locomotion + model-based manipulation (Ma et al., RA-L 2022).

Importing ``lab`` is cheap on purpose: subpackages pull in MuJoCo, Pinocchio, CasADi or
torch only when they are imported themselves.

Subpackages, in dependency order (each imports only those above it):
    lab.paths     where the repository keeps policies, scenes, the base model, caches
    lab.robot     the one ALMA description -> MuJoCo model, Pinocchio model, CasADi FK
    lab.terrain   seeded heightfield terrains (flat, rough, steps, stairs) + height lookup
    lab.wrench    the wrench sequence generator of paper Sec. III-C (eq. 4-5)
    lab.dynamics  the arm's inverse dynamics and the wrench prediction from an MPC plan
    lab.envs      the vectorised locomotion environment (rsl-rl VecEnv) and its terms
    lab.learning  policies: the teacher and student networks, distillation, loading
    lab.control   the arm MPC, workspace, IK, arm controllers, the policy as deployed
    lab.app       the simulation loop (AlmaSim), the viser viewer, recording and replay
    lab.eval      evaluations: teacher criteria, soaks, base-model fit, training curves
    lab.experiments  the paper's experiments, their result files and REPORT.md
    lab.bench     benchmarks that print figures
    lab.train     the training CLI (teacher, student)
"""

__version__ = "0.1.0"
