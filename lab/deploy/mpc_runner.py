"""Where one simulation's arm MPC solves: in the loop, or pipelined beside it, in a worker
thread or in a child process.

In the loop (``pipelined`` False) each MPC tick solves from the state it is given and its
plan is used at once. Pipelined, the solve started at an MPC tick, from the state copied
then, runs beside the loop while the loop steps; the next tick takes its plan and starts
the next solve, so each plan is used from one MPC period after the state it was planned
from. ``worker`` says where that solve runs: ``"thread"`` (CasADi and HPIPM release the
GIL) or ``"process"`` (``lab.deploy.mpc_process``: the same plans to the bit, without the
tick's Python contending with the loop's for the GIL). A lost child process hands over to
a thread: ``lost`` then says why, once. The tick order never depends on timing, so a
pipelined run is deterministic.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

from lab.control.mpc import MpcConfig, MpcResult
from lab.deploy.mpc_process import MpcProcess, MpcProcessError, solve_tick

MPC_WORKERS = ("thread", "process")  # where a pipelined MPC solves

Plan = tuple[MpcResult, float]  # a plan and its solve time (ms)


class MpcRunner:
    """One simulation's MPC solves (module docstring). ``tick`` and ``drop`` return the
    plans that became ready, in order, for the caller to take."""

    def __init__(self, config: MpcConfig | None, pipelined: bool, worker: str) -> None:
        if worker not in MPC_WORKERS:
            raise ValueError(f"mpc_worker must be one of {MPC_WORKERS}; got {worker!r}")
        self.config = config
        self.pipelined = pipelined
        self.worker = worker
        self.proc: MpcProcess | None = None
        self.pending: Future | None = None  # the thread's solve in flight
        self.lost: str | None = None  # why the child process was lost, until read
        self._pool: ThreadPoolExecutor | None = None
        self._reset = True  # the MPC was reset since the process's last tick

    def mark_reset(self) -> None:
        """The MPC was reset (or rebuilt): the child process resets its twin next tick."""
        self._reset = True

    def process(self) -> MpcProcess | None:
        """The child process when the pipelined MPC runs in one (started on first use)."""
        if self.pipelined and self.worker == "process" and self.proc is None:
            self.proc = MpcProcess(self.config)
            self._reset = True
        return self.proc if self.pipelined else None

    def call(self, fn: Callable[[], None]) -> None:
        """``fn()`` on the child process; if it is lost, solves go to a thread from then
        on (``lost`` says why)."""
        try:
            fn()
        except MpcProcessError as e:
            self.close()
            self.worker = "thread"
            self.lost = str(e)

    def tick(self, job: tuple, arm_config: str) -> list[Plan]:
        """One MPC tick on ``job`` (``solve_tick``'s arguments, the MPC first)."""
        plans: list[Plan] = []
        proc = self.process()
        if not self.pipelined:
            plans += self.drop(keep=True)  # the pipelining was just switched off
            plans.append(solve_tick(*job))
        elif proc is not None:
            reset, self._reset = self._reset, False

            def on_process() -> None:
                if proc.in_flight:
                    plans.append(proc.take())
                proc.submit(job[0], arm_config, reset, *job[1:])

            self.call(on_process)
        if self.pipelined and self.proc is None:
            if self.pending is not None:
                plans.append(self.pending.result())
            if self._pool is None:
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="alma-mpc")
            self.pending = self._pool.submit(solve_tick, *job)
        return plans

    def drop(self, keep: bool = False) -> list[Plan]:
        """Wait for a solve in flight and discard it (before the MPC or the model is
        rebuilt or reset); ``keep``: return its plan instead."""
        plans: list[Plan] = []
        if self.pending is not None:
            res = self.pending.result()
            self.pending = None
            if keep:
                plans.append(res)
        proc = self.proc
        if proc is not None and proc.in_flight:
            if keep:
                self.call(lambda: plans.append(proc.take()))
            else:
                proc.discard()
        return plans

    def prepare(self, arm_config: str, wait_compiled: bool = False) -> list[Plan]:
        """Have the child process (if one runs) build the MPC of ``arm_config``; with
        ``wait_compiled``, wait until its compiled QP construction is installed."""
        proc = self.process()
        if proc is None:
            return []
        if not wait_compiled:
            self.call(lambda: proc.prepare(arm_config, wait=False))
            return []
        plans = self.drop(keep=True)
        self.call(lambda: proc.prepare(arm_config, wait_compiled=True))
        return plans

    @property
    def pid(self) -> int | None:
        """The child process's id, if one runs."""
        return None if self.proc is None else self.proc.pid

    def close(self) -> None:
        """End the child process, if any (a solve in flight is dropped)."""
        if self.proc is not None:
            self.proc.close()
            self.proc = None
