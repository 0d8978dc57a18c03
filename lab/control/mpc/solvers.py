"""Solvers of the arm MPC's OCP (``ocp.Ocp``) and the code generation they use.

Solver (compared with converged IPOPT by ``python -m lab.bench.mpc``): real-time iteration,
one Gauss-Newton SQP step per control tick, warm-started from the previous plan shifted by
the elapsed time. Per tick one CasADi MX Function, evaluated through a ``FunctionBuffer``
on preallocated numpy arrays, does everything (``RtiSolver``): shift the previous plan,
build the QP at it (SX: Gauss-Newton Hessian ``J_r^T J_r``, gradient ``J_r^T r``,
constraint Jacobian; the torque rows' RNEA and its Jacobian per node from a small function
compiled to C, ``compile_torque``), solve it with HPIPM (stage structure ``[u_0, x_1, u_1,
...]``: x_0 is the measured state, not a variable, so the plan starts there exactly;
``g = [gap_0, con_0, gap_1, ...]``; ``mode='speed_abs'``, ``mu0 = qp_mu0``, exit at
complementarity ``qp_tol``, at most ``qp_iter_max`` iterations, which bounds the ticks
after a target jump) and add the step. The QP's variables leave out what no input moves:
the base height, roll and pitch follow from ``x_0`` in closed form, and with a welded base
(``mobile_base`` False) the whole base pose is constant and there is no base command; so
two QP variants are built (mobile or not), ``mobile_base`` picks one per tick. The plan
keeps the full layout above. Everything is built once per arm configuration; a tick changes
only numbers (guess, parameters).

``IpoptSolver`` solves the same OCPs to convergence, for comparisons.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from lab.control.mpc.ocp import ArmProblem, Ocp, shift_expr
from lab.paths import jit_cache

# -ffp-contract=off: no fused multiply-adds, so the library computes what CasADi's virtual
# machine computes, to the bit, on every platform
_CC_FLAGS = "-O2 -ffp-contract=off -fPIC -shared"


def _c_source(fn: ca.Function) -> tuple[str, Path] | None:
    """``fn``'s generated C code and the library it compiles to (``lab.paths.jit_cache``,
    named by a hash of the code); None without a compiler."""
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        return None
    gen = ca.CodeGenerator(fn.name() + ".c", {"with_header": False})
    gen.add(fn)
    code = gen.dump()
    key = hashlib.sha256((code + _CC_FLAGS).encode()).hexdigest()[:20]
    return code, jit_cache() / f"{fn.name()}_{key}.so"


def _build(name: str, code: str, lib: Path) -> None:
    """Compile ``code`` to ``lib``: atomic (written aside, then renamed), and once per
    library across processes (a lock file beside it; a second builder finds it built)."""
    cc = shutil.which("cc") or shutil.which("gcc") or "cc"
    lib.parent.mkdir(parents=True, exist_ok=True)
    with (
        open(lib.with_suffix(".lock"), "w") as lock,
        tempfile.TemporaryDirectory(dir=lib.parent) as tmp,
    ):
        fcntl.flock(lock, fcntl.LOCK_EX)
        if lib.exists():
            return
        src = Path(tmp) / f"{name}.c"
        src.write_text(code)
        out = Path(tmp) / lib.name
        cmd = [cc, *_CC_FLAGS.split(), "-o", str(out), str(src)]
        subprocess.run(cmd, check=True, capture_output=True, timeout=300)
        os.replace(out, lib)


def _load(fn: ca.Function, lib: Path) -> ca.Function | None:
    compiled = ca.external(fn.name(), str(lib))
    if compiled.n_in() != fn.n_in() or compiled.n_out() != fn.n_out():
        return None
    return compiled


_FAILURES = (OSError, RuntimeError, subprocess.SubprocessError)


def compiled(fn: ca.Function) -> ca.Function | None:
    """``fn`` compiled to C with the system compiler (``cc -O2``) and loaded back, cached
    by a hash of the generated code (``lab.paths.jit_cache``). None when no compiler is
    found or anything fails: the caller keeps CasADi's virtual machine."""
    try:
        src = _c_source(fn)
        if src is None:
            return None
        if not src[1].exists():
            _build(fn.name(), *src)
        return _load(fn, src[1])
    except _FAILURES:
        return None


class CompiledLater:
    """``fn`` compiled as ``compiled`` does, with the compiler run in a background thread
    when the library is not cached yet (C code is generated here; the thread only runs
    the compiler). ``get(wait_s)`` returns the loaded function once it is built, None
    before that and for good when there is no compiler or the build failed."""

    def __init__(self, fn: ca.Function) -> None:
        self.fn, self._lib = fn, None
        self._done = threading.Event()
        try:
            src = _c_source(fn)
        except _FAILURES:
            src = None
        if src is None:
            self._done.set()
        elif src[1].exists():
            self._lib = src[1]
            self._done.set()
        else:
            threading.Thread(target=self._run, args=src, daemon=True).start()

    def _run(self, code: str, lib: Path) -> None:
        try:
            _build(self.fn.name(), code, lib)
            self._lib = lib
        except _FAILURES:
            pass
        finally:
            self._done.set()

    @property
    def done(self) -> bool:
        """Whether the build has ended (built, failed, or there was nothing to build)."""
        return self._done.is_set()

    def get(self, wait_s: float | None = 0.0) -> ca.Function | None:
        """The compiled function, waiting up to ``wait_s`` (None: until it is built)."""
        if not self._done.wait(wait_s) or self._lib is None:
            return None
        try:
            return _load(self.fn, self._lib)
        except _FAILURES:
            return None


def bind(fn: ca.Function, args: list[np.ndarray]) -> tuple[Any, Callable[[], Any], list]:
    """A ``FunctionBuffer`` of ``fn`` reading ``args`` and writing into new arrays, so a
    call converts nothing (``Function.call`` converts every numpy argument to a DM and
    every result back, element by element). Returns the buffer, its evaluation and
    ``[*args, *outputs]`` (keep them alive with the buffer)."""
    buf, run = fn.buffer()
    outs = [np.zeros(max(1, fn.nnz_out(i))) for i in range(fn.n_out())]
    set_arg: Any = buf.set_arg  # the SWIG signature is (i, buffer); its stub adds a size
    set_res: Any = buf.set_res
    for i, a in enumerate(args):
        set_arg(i, a.data)
    for i, a in enumerate(outs):
        set_res(i, a.data)
    return buf, run, [*args, *outs]


@dataclass(frozen=True)
class RtiParts:
    """One RTI variant: ``z_lin(w_prev, shift_s, p)`` the shifted guess in the solver's
    variables (``x_0`` the measured state); ``tau_args(z, p)`` the torque function's
    inputs (None without a torque bound); ``qp(z, p[, tau, dtau]) -> (H, g, A, lba, uba,
    lbx, ubx, w)`` the Gauss-Newton QP in the step of ``z`` after ``x_0`` and the guess in
    the full layout; ``conic`` HPIPM; ``sel`` the full-layout index of each QP variable."""

    z_lin: ca.Function
    tau_args: ca.Function | None
    qp: ca.Function
    conic: ca.Function
    sel: np.ndarray


class RtiSolver:
    """One real-time iteration: ``call(w_prev, shift_s, p, mobile) -> w`` (numpy, the full
    layout) shifts the previous plan by ``shift_s`` (in ``[0, dt)``), linearises there
    (``x_0`` set to the measured state), solves the QP with HPIPM and applies the step:
    one MX Function per variant, evaluated through a ``FunctionBuffer`` on preallocated
    arrays.

    With ``compile_qp`` the QP's construction (``RtiParts.qp``, an SX function of some
    10^4 instructions) is compiled to C (``CompiledLater``): until the library is built,
    CasADi's virtual machine evaluates it; the first call after that rebuilds the variant
    with the compiled one. Both produce the same numbers to the bit (tested), so when the
    swap happens changes nothing but the time. ``qp_compiled`` says which variants use it.

    CasADi 3.8 pitfalls met here: HPIPM segfaults when one of its inputs or outputs is
    left unconnected (inside an MX Function or a buffer), so all are wired; and a buffer
    on the conic itself carried state from one solve to the next (wrong steps after a
    target jump), while the buffered MX Function matches ``conic.call`` (tested)."""

    def __init__(
        self,
        variants: dict[bool, RtiParts],
        tau_map: ca.Function | None,
        nw: int,
        n_p: int,
        compile_qp: bool = False,
    ) -> None:
        self.w_prev = np.zeros(nw)
        self.shift = np.zeros(1)
        self.p = np.zeros(n_p)
        self.nw, self.n_p, self.tau_map = nw, n_p, tau_map
        self.functions: dict[bool, ca.Function] = {}
        self.qp_compiled: dict[bool, bool] = {}
        self._parts = variants
        self._run: dict[bool, tuple[Callable[[], Any], np.ndarray]] = {}
        self._keep: dict[bool, Any] = {}
        self._later: dict[bool, CompiledLater] = {}
        # ``call`` and ``swap_compiled`` hold it: a swap frees the buffers a call runs on
        self._lock = threading.RLock()
        for mobile, v in variants.items():
            self._install(mobile, v.qp)
            self.qp_compiled[mobile] = False
            if compile_qp:
                self._later[mobile] = CompiledLater(v.qp)
        self.swap_compiled(0.0)

    def _install(self, mobile: bool, qp_fn: ca.Function) -> None:
        v = self._parts[mobile]
        wp, sh = ca.MX.sym("w_prev", self.nw), ca.MX.sym("shift_s")
        pp = ca.MX.sym("p", self.n_p)
        z = v.z_lin(wp, sh, pp)
        torque: list[Any] = []
        if v.tau_args is not None and self.tau_map is not None:
            torque = self.tau_map.call(v.tau_args.call([z, pp]))
        qp = qp_fn.call([z, pp, *torque])
        nz = v.conic.nnz_in(7)
        sol = v.conic(
            h=qp[0],
            g=qp[1],
            a=qp[2],
            lba=qp[3],
            uba=qp[4],
            lbx=qp[5],
            ubx=qp[6],
            x0=ca.DM.zeros(nz),
            lam_x0=ca.DM.zeros(nz),
            lam_a0=ca.DM.zeros(v.conic.nnz_in(9)),
        )
        scatter = ca.DM.triplet(v.sel.tolist(), list(range(nz)), ca.DM.ones(nz), self.nw, nz)
        fn = ca.Function(
            "arm_mpc_rti",
            [wp, sh, pp],
            [qp[7] + ca.mtimes(scatter, sol["x"]), sol["cost"], sol["lam_a"], sol["lam_x"]],
            ["w_prev", "shift_s", "p"],
            ["w", "cost", "lam_a", "lam_x"],
        )
        buf, run, arrays = bind(fn, [self.w_prev, self.shift, self.p])
        self.functions[mobile] = fn
        self._run[mobile] = (run, arrays[3])
        self._keep[mobile] = (fn, buf, arrays)  # alive as long as the buffers

    def swap_compiled(self, wait_s: float | None = 0.0) -> bool:
        """Install the compiled QP construction of each variant whose library is built
        (waiting up to ``wait_s`` per variant; None: until built); True when no build
        is pending (``qp_compiled`` then says which variants run compiled code)."""
        with self._lock:  # never while another thread is inside ``call``
            for mobile, later in list(self._later.items()):
                if not later.done and wait_s == 0.0:
                    continue
                fn = later.get(wait_s)
                if fn is not None:
                    self._install(mobile, fn)
                    self.qp_compiled[mobile] = True
                    del self._later[mobile]
                elif later.done:  # no compiler, or the build failed: keep the VM
                    del self._later[mobile]
            return not self._later

    def call(self, w_prev: np.ndarray, shift_s: float, p: np.ndarray, mobile: bool) -> np.ndarray:
        if self._later:
            self.swap_compiled(0.0)
        with self._lock:
            run, w = self._run[mobile]
            self.w_prev[:] = w_prev
            self.shift[0] = shift_s
            self.p[:] = p
            run()
            return w.copy()


class IpoptSolver:
    """The same OCPs solved to convergence by IPOPT, with ``RtiSolver``'s call."""

    def __init__(
        self,
        variants: dict[bool, tuple[Any, ca.Function, ca.Function, ca.Function]],
        shift: ca.Function,
    ) -> None:
        self.variants, self.shift = variants, shift
        self._last = variants[False][0]

    def call(self, w_prev: np.ndarray, shift_s: float, p: np.ndarray, mobile: bool) -> np.ndarray:
        nlp, guess, expand, bounds = self.variants[mobile]
        w0 = self.shift(w_prev, shift_s)
        lbz, ubz, lbg, ubg = bounds.call([p])
        self._last = nlp
        args = {"x0": guess(w0, p), "p": p, "lbx": lbz, "ubx": ubz, "lbg": lbg, "ubg": ubg}
        return np.asarray(expand(nlp.call(args)["x"], p)).ravel()

    def stats(self) -> dict[str, Any]:
        return self._last.stats()


def rti_parts(prob: ArmProblem, ocp: Ocp) -> RtiParts:
    """The pieces of one real-time iteration on ``ocp`` (see ``RtiParts``)."""
    cfg, K, nxq, z, p = prob.config, prob.K, ocp.nxq, ocp.z, ocp.p
    # The QP's variables are the step in z without x_0's (x_0 is the measured state: its
    # step is zero), so HPIPM's first stage has no state (``nx[0] = 0``) and x_0 enters
    # through the first dynamics rows' constant. As a variable boxed to [0, 0] instead,
    # x_0 moved by up to ~1e-2 when the interior point stopped at its iteration cap, and
    # the plan then started away from the measured state.
    step = z[nxq:]
    Jr = ca.jacobian(ocp.r, step)
    H = Jr.T @ Jr
    grad = Jr.T @ ocp.r + ca.DM(ocp.lin[nxq:])
    lbx = ca.DM(ocp.lbz[nxq:]) - step
    ubx = ca.DM(ocp.ubz[nxq:]) - step
    lba, uba = ca.DM(ocp.lbg) - ocp.g, ca.DM(ocp.ubg) - ocp.g
    jac_g = ocp.jac_g[:, nxq:]
    qp_in = [z, p, *(ocp.torque_in or ())]
    qp = ca.Function("arm_mpc_qp", qp_in, [H, grad, jac_g, lba, uba, lbx, ubx, ocp.w_full])
    wp, sh = ca.SX.sym("w_prev", prob.nw), ca.SX.sym("shift_s")
    wg = shift_expr(prob, wp, sh)
    z_lin = ca.Function(
        "arm_mpc_guess", [wp, sh, p], [ca.vertcat(ocp.x0_q, wg[ocp.sel[nxq:].tolist()])]
    )
    tau_args = None
    if ocp.torque_args is not None:
        tau_args = ca.Function("arm_mpc_tau_args", [z, p], ocp.torque_args)
    conic = ca.conic(
        "arm_mpc_hpipm",
        "hpipm",
        {"h": H.sparsity(), "a": jac_g.sparsity()},
        {
            "N": K,
            "nx": [0] + [nxq] * K,
            "nu": [ocp.nuq] * K + [0],
            "ng": ocp.ncon,
            "print_time": False,
            "error_on_fail": False,
            "hpipm": {
                "mode": "speed_abs",
                "iter_max": cfg.qp_iter_max,
                "mu0": cfg.qp_mu0,
                "res_m_max": cfg.qp_tol,
            },
        },
    )
    return RtiParts(z_lin, tau_args, qp, conic, ocp.sel[nxq:])


def tau_jac_map(prob: ArmProblem) -> tuple[ca.Function, bool]:
    """``(roll/pitch (2, K), q, qd, qdd (n, K), load (1, K)) -> (tau (nt, K), [dtau_k/d(q,
    qd, qdd)]_k (nt, 3 n K))`` for the bounded joints at every node: the torque rows of
    the QP, and whether it is compiled to C (``config.compile_torque`` and a compiler
    found; ``compiled``). ``python -m lab.bench.mpc`` times both."""
    n, jt = prob.n, prob.tau_joints.tolist()
    rp, q, qd, qdd, load = (
        ca.SX.sym("rp", 2),
        ca.SX.sym("q", n),
        ca.SX.sym("qd", n),
        ca.SX.sym("qdd", n),
        ca.SX.sym("load"),
    )
    tau = prob.arm_rnea(rp, q, qd, qdd, load)[jt]
    jac = ca.densify(ca.jacobian(tau, ca.vertcat(q, qd, qdd)))
    fn = ca.Function("alma_arm_tau_jac", [rp, q, qd, qdd, load], [tau, jac])
    built = compiled(fn) if prob.config.compile_torque else None
    return (built or fn).map(prob.K), built is not None


def ipopt_parts(prob: ArmProblem, ocp: Ocp) -> tuple[Any, ca.Function, ca.Function, ca.Function]:
    """IPOPT on ``ocp`` (converged, for comparisons), with the maps full -> solver
    variables (``x_0`` from ``p``), solver variables -> full and the bounds."""
    z, p, nxq = ocp.z, ocp.p, ocp.nxq
    f = 0.5 * ca.sumsqr(ocp.r) + ca.dot(ca.DM(ocp.lin), z)
    opts: dict[str, Any] = {
        "print_time": False,
        "error_on_fail": False,
        "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-8, "max_iter": 200},
    }
    nlp = ca.nlpsol("arm_mpc_ipopt", "ipopt", {"x": z, "p": p, "f": f, "g": ocp.g}, opts)
    wg = ca.SX.sym("w_guess", prob.nw)
    guess = ca.Function("guess", [wg, p], [ca.vertcat(ocp.x0_q, wg[ocp.sel[nxq:].tolist()])])
    bounds = ca.Function(
        "bounds",
        [p],
        [
            ca.vertcat(ocp.x0_q, ca.DM(ocp.lbz[nxq:])),
            ca.vertcat(ocp.x0_q, ca.DM(ocp.ubz[nxq:])),
            ca.DM(ocp.lbg),
            ca.DM(ocp.ubg),
        ],
    )
    return nlp, guess, ca.Function("expand", [z, p], [ocp.w_full]), bounds
