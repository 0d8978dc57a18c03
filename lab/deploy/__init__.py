"""The deployed loop, without a GUI: ALMA in MuJoCo with the arm MPC (in the loop, a thread
or a child process), the wrench prediction and the locomotion policy on the legs
(``AlmaSim``). The viewer, the evaluations, the experiments and the benchmarks all drive
this loop."""

from lab.deploy.sim import AlmaSim

__all__ = ["AlmaSim"]
