"""The arm MPC in a child process: ticks of ``ArmMpc`` beside the loop without the GIL.

CasADi's solve releases the GIL, but the MPC tick around it (state clamping, the target's
preparation, the result's arrays: about 0.4 ms a tick) is Python. In a worker *thread*
that Python contends with the loop's own for the one interpreter lock, and the loop's
policy and physics steps then take up to 1.5x their time. ``MpcProcess`` runs the ticks
in a child process with its own interpreter instead.

The child keeps one ``ArmMpc`` per arm configuration, built as the parent builds its own
(``build_alma(arm)``, the same ``MpcConfig``, the default base model), so it computes the
same plans as the parent's would to the bit: it is the parent's MPC twin, whose warm start
and command state live in the child. The parent's own ``ArmMpc`` is still used for what is
not a tick (the workspace, the plan's end-effector path and torques). ``submit`` sends a
tick (with ``reset`` when the parent's MPC was reset since the last one); ``take``
receives its ``MpcResult`` and the solve's wall time, with the parent's functions for
``ee_w`` and ``tau`` attached. One tick is in flight at a time.

A child that dies, fails to build, or does not answer within ``ANSWER_TIMEOUT_S`` raises
``MpcProcessError`` in the parent, which then solves in a thread (``lab.deploy.sim``).
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import time
import traceback
import weakref
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from lab.control.mpc import ArmMpc, MpcConfig, MpcResult
from lab.paths import REPO

ANSWER_TIMEOUT_S = 120.0  # a child silent this long is killed (a first build takes ~5 s)


def solve_tick(
    mpc: ArmMpc,
    own: bool,
    base: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    target: np.ndarray,
    t: float,
    twist: np.ndarray,
    command: np.ndarray | None,
    gait_phase: float | None = None,
    load_kg: float = 0.0,
) -> tuple[MpcResult, float]:
    """One MPC tick on copied inputs (so it may run beside the loop: in the loop, a thread
    or the child), the base walking when ``own``, ``load_kg`` known in the hand; the
    result and its wall time (ms)."""
    t0 = time.perf_counter()
    mpc.mobile_base = own
    mpc.set_payload(load_kg)
    res = mpc.step(base, q, qd, target, t, base_twist=twist, command=command,
                   gait_phase=gait_phase)  # fmt: skip
    return res, 1e3 * (time.perf_counter() - t0)


class MpcProcessError(RuntimeError):
    """The MPC's child process died, or could not build or run an MPC."""


def _serve(rx: Connection, tx: Connection) -> None:
    """The child's loop. The first message is the ``MpcConfig`` (or None); then
    ("prepare", arm, wait_compiled) builds the arm's MPC and answers ("ready", None);
    ("tick", arm, reset, own, *state) answers ("plan", (result, ms)); ("stop",) or the
    parent's end of the pipe closing ends it. A failure answers ("error", text)."""
    from lab.robot import build_alma

    mpcs: dict[str, ArmMpc] = {}
    try:
        config: MpcConfig | None = rx.recv()
    except (EOFError, OSError):
        return

    def mpc_of(arm: str, wait_compiled: bool = False) -> ArmMpc:
        if arm not in mpcs:
            mpcs[arm] = ArmMpc(build_alma(arm), config)
        if wait_compiled:
            mpcs[arm].solver.swap_compiled(None)
        return mpcs[arm]

    while True:
        try:
            msg = rx.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        try:
            if msg[0] == "stop":
                return
            if msg[0] == "prepare":
                mpc_of(msg[1], msg[2])
                tx.send(("ready", None))
                continue
            _, arm, reset, *state = msg
            mpc = mpc_of(arm)
            if reset:
                mpc.reset()
            res, ms = solve_tick(mpc, *state)
            tx.send(("plan", (dataclasses.replace(res, ee_fn=None, tau_fn=None), ms)))
        except Exception:  # answer, never die silently
            try:
                tx.send(("error", traceback.format_exc(limit=3)))
            except OSError:  # the parent is gone
                return


class MpcProcess:
    """A child process that runs ``ArmMpc`` ticks (module docstring)."""

    def __init__(self, config: MpcConfig | None) -> None:
        # A fresh interpreter (``python -m lab.deploy.mpc_process``), not a fork of this
        # threaded process (viser, torch) nor a multiprocessing spawn, which re-imports the
        # caller's main script; two pipes carry the pickled messages.
        down_r, down_w = os.pipe()
        up_r, up_w = os.pipe()
        env = dict(os.environ)
        root = str(REPO)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "lab.deploy.mpc_process", str(down_r), str(up_w)],
            pass_fds=(down_r, up_w), stdin=subprocess.DEVNULL, env=env,
        )  # fmt: skip
        os.close(down_r)
        os.close(up_w)
        self._tx = Connection(down_w, readable=False)
        self._rx = Connection(up_r, writable=False)
        self._tx.send(config)
        # the child ends when this object does (its pipe closes: EOF), or at ``close``
        self._finalizer = weakref.finalize(self, _end, self._proc, self._tx, self._rx)
        self._waiting: str | None = None  # the answer kind owed by the child, if any
        self._twin: ArmMpc | None = None  # the parent's MPC of the tick in flight

    @property
    def pid(self) -> int:
        return self._proc.pid

    @property
    def in_flight(self) -> bool:
        """Whether a tick was submitted and not taken."""
        return self._waiting == "plan"

    def _send(self, msg: tuple) -> None:
        if self._waiting == "ready":  # a build started by ``prepare(..., wait=False)``
            self._recv("ready")
        if self._waiting is not None:
            raise RuntimeError(f"an MPC {self._waiting!r} answer is still owed")
        try:
            self._tx.send(msg)
        except (OSError, ValueError) as e:
            raise MpcProcessError(f"the MPC process is gone ({e!r})") from None

    def _recv(self, kind: str) -> Any:
        try:
            if not self._rx.poll(ANSWER_TIMEOUT_S):
                self._proc.kill()
                raise EOFError(f"no answer in {ANSWER_TIMEOUT_S:.0f} s")
            got, payload = self._rx.recv()
        except (EOFError, OSError) as e:
            self._waiting = None
            raise MpcProcessError(f"the MPC process died ({e!r})") from None
        self._waiting = None
        if got == "error":
            raise MpcProcessError(f"the MPC process failed:\n{payload}")
        assert got == kind, (got, kind)
        return payload

    def prepare(self, arm: str, wait_compiled: bool = False, wait: bool = True) -> None:
        """Build ``arm``'s MPC in the child now (and, with ``wait_compiled``, install its
        compiled QP construction); ``wait``: until it is built, else the next call waits."""
        self._send(("prepare", arm, wait_compiled))
        self._waiting = "ready"
        if wait:
            self._recv("ready")

    def submit(self, twin: ArmMpc, arm: str, reset: bool, own: bool, *state: Any) -> None:
        """Start a tick of ``arm``'s MPC on ``state`` = (base pose, q, qd, target, t,
        twist, command, gait phase), as ``solve_tick`` takes them after ``own``; ``twin`` is the
        parent's MPC of that arm."""
        self._send(("tick", arm, reset, own, *state))
        self._waiting, self._twin = "plan", twin

    def take(self) -> tuple[MpcResult, float]:
        """The tick in flight's plan (the parent's plan functions attached) and its solve's
        wall time (ms)."""
        twin = self._twin
        res, ms = self._recv("plan")
        assert twin is not None
        return dataclasses.replace(res, ee_fn=twin._ee_of_plan, tau_fn=twin._tau_of_plan), ms

    def discard(self) -> None:
        """Wait for the tick in flight, if any, and drop it."""
        if self._waiting == "plan":
            try:
                self.take()
            except MpcProcessError:
                pass

    def close(self) -> None:
        """End the child (a tick in flight is dropped)."""
        self.discard()
        self._finalizer()


def _end(proc: subprocess.Popen, tx: Connection, rx: Connection) -> None:
    """Ask the child to stop, close the pipes, and wait for it (kill it after 5 s)."""
    try:
        tx.send(("stop",))
    except (OSError, ValueError):
        pass
    tx.close()
    rx.close()
    try:
        proc.wait(5.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


if __name__ == "__main__":
    _serve(
        Connection(int(sys.argv[1]), writable=False), Connection(int(sys.argv[2]), readable=False)
    )
