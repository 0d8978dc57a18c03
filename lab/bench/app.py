"""Benchmark: the app's live loop, headless and in the browser (prints figures, asserts none).

    python -m lab.bench.app [--arm heavy] [--policy NAME] [--seconds 10] [--window 6]
                            [--no-browser]

1. Headless real-time factor of the whole loop of ``AlmaSim`` (physics 200 Hz, arm MPC
   100 Hz, wrench prediction + locomotion policy 50 Hz, computed-torque arm), unthrottled,
   with the loop time broken down into physics / policy / MPC / wrench / the rest (arm
   controller, measured mount wrench, bookkeeping) and the IK of target changes. The
   end-effector target alternates between two reachable points every second, as if a
   gizmo were dragged. The floor is 3x real time, so that experiments can reuse the loop.
   Run three times: (a) sequential, as the experiments run it, and with the MPC solving
   beside the loop (``lab.deploy.sim`` docstring) (b) in a thread, as the app runs it, and (c)
   in its own process; there the loop's "MPC" part is its wait for the worker, and the
   worker's solve time is printed beside it.
2. The app's loop (MPC thread) with the viewer's per-frame streaming to viser (30 frames/s
   of simulated time: batched body poses, wrench arrows, planned path inside
   ``server.atomic()``, plots every third frame), no client connected: the factor the app
   could reach unthrottled; 2b the same in compare mode (a second robot, ``--compare``,
   stepped in lockstep); 2c the physics alone of two robots as two models against one.
3. Server CPU per connected client: the viewer's real, paced ``loop()`` in a thread; the
   process's CPU time (all its threads: sim loop and viser's websocket) and the MPC's
   child process's, per wall second, with 0, 1 and 2 headless chromium pages connected
   (Debian's ``/usr/bin/chromium``),
   and the real-time factor the loop kept meanwhile.
4. Time to the first rendered frame in headless chromium (software WebGL): ``page.goto``
   to the GUI being up, and to ``client.get_render()`` returning (which blocks until the
   browser drew a frame and sent it back); 4b with a fresh server and browser on flat
   ground and on the largest terrain (the curriculum grid): the page time at which a frame
   first drew the robot (``lab.app.browser.draw_probe``: a WebGL triangle count in the
   page, no screenshot), and the first ``get_render`` beside it.

The locomotion policy is the newest ``policies/runs/*/latest.pt`` if any, else "stand".
Timings depend on what else runs on the machine (the header prints the load average):
compare runs on the same machine and load.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

from lab.app.browser import CHROMIUM, CHROMIUM_ARGS, first_draw_s, robot_probe

FPS = 30.0  # the viewer's default frame rate
TARGET_OFFSETS_W = np.array([[0.10, 0.15, -0.15], [0.05, -0.15, 0.05]])  # m, from the EE


def newest_policy() -> str | None:
    """The app's name of the newest training snapshot, or None (then: stand)."""
    from lab.learning.manifest import POLICIES_DIR, available_policies, snapshot_name

    ckpts = sorted(POLICIES_DIR.glob("runs/*/latest.pt"), key=lambda p: p.stat().st_mtime)
    if not ckpts:
        return None
    name = snapshot_name(ckpts[-1].parent.name)
    return name if name in available_policies() else None


@dataclass
class Breakdown:
    """Accumulated wall time (s) per part of the loop."""

    parts: dict[str, float] = field(default_factory=dict)
    calls: dict[str, int] = field(default_factory=dict)

    side: dict[str, float] = field(default_factory=dict)  # time outside the loop's thread

    def add(self, part: str, seconds: float) -> None:
        self.parts[part] = self.parts.get(part, 0.0) + seconds
        self.calls[part] = self.calls.get(part, 0) + 1

    def solo(self, part: str, seconds: float) -> None:
        """Time spent beside the loop (another thread): reported, not in the breakdown."""
        self.side[part] = self.side.get(part, 0.0) + seconds


def instrument(sim, bd: Breakdown) -> None:
    """Wrap the sim's MPC and policy ticks so their own timers accumulate into ``bd``."""
    mpc_tick, policy_tick = sim._mpc_tick, sim._policy_tick

    def timed_mpc() -> None:
        mpc_tick()
        if sim.mpc_thread:  # the loop only waits for the worker and starts the next solve
            bd.add(f"MPC (waiting for its {sim.mpc_worker})", 1e-3 * sim.stats.mpc_wait_ms)
            bd.solo("MPC solve (worker)", 1e-3 * sim.stats.mpc_ms)
        else:
            bd.add("MPC", 1e-3 * sim.stats.mpc_ms)

    def timed_policy() -> None:
        policy_tick()
        bd.add("wrench", 1e-3 * sim.stats.wrench_ms)
        bd.add("policy", 1e-3 * sim.stats.policy_ms)

    sim._mpc_tick = timed_mpc  # type: ignore[method-assign]
    sim._policy_tick = timed_policy  # type: ignore[method-assign]


def run_loop(
    sim,
    seconds: float,
    bd: Breakdown,
    per_frame: Callable[[int], None] | None = None,
    twin=None,
) -> tuple[float, float]:
    """Step ``seconds`` of simulated time in frames of 1/FPS, one physics step per call
    (so ``stats.physics_ms`` is that step's); ``per_frame(frame)`` runs after each frame;
    compare mode's ``twin`` (an ``AlmaSim``) is stepped in lockstep, its target set as
    the viewer sets it (``lab.app.compare.twin_target``).
    Returns (wall time, simulated time) in s: a frame is a whole number of physics steps
    (7 x 5 ms at 30 frames/s, as in the viewer), so the simulated time is not ``seconds``."""
    dt = sim.model.opt.timestep
    steps_per_frame = max(1, round(1.0 / FPS / dt))
    frames = round(seconds * FPS)
    ee0, sim_t0 = sim.ee_w, sim.time
    t0 = time.perf_counter()
    for f in range(frames):
        k = int(f / FPS)  # a new target every second
        if f % round(FPS) == 0:
            t = time.perf_counter()
            p = ee0 + TARGET_OFFSETS_W[k % 2]
            if twin is not None:
                from lab.app.compare import twin_target

                twin.set_target(twin_target(sim, twin, p))
            sim.set_target(p)
            bd.add("target (IK)", time.perf_counter() - t)
        for _ in range(steps_per_frame):
            sim.step(1)
            bd.add("physics", 1e-3 * sim.stats.physics_ms)
            if twin is not None:
                t = time.perf_counter()
                twin.step(1)
                bd.add("the second robot (all of its loop)", time.perf_counter() - t)
        if per_frame is not None:
            per_frame(f)
        if sim.diverged:
            break
    return time.perf_counter() - t0, sim.time - sim_t0


def print_breakdown(bd: Breakdown, wall: float, sim_s: float) -> None:
    accounted = sum(bd.parts.values())
    rows = [*bd.parts.items(), ("other (arm control, mount wrench, loop)", wall - accounted)]
    print(f"    {'part':<40} {'ms / sim s':>10} {'share':>6} {'calls / sim s':>13} {'ms/call':>8}")
    for part, s in rows:
        n = bd.calls.get(part, 0)
        per_call = f"{1e3 * s / n:8.3f}" if n else f"{'':>8}"
        rate = f"{n / sim_s:13.0f}" if n else f"{'':>13}"
        print(f"    {part:<40} {1e3 * s / sim_s:10.1f} {s / wall:6.1%} {rate} {per_call}")


def thread_cpu_s(native_id: int) -> float:
    """CPU time (user + system, s) of one thread of this process (Linux ``/proc``)."""
    return _proc_cpu_s(f"/proc/self/task/{native_id}/stat")


def process_cpu_s(pid: int | None) -> float:
    """CPU time (user + system, s) of another process (Linux ``/proc``); 0 for None."""
    return 0.0 if pid is None else _proc_cpu_s(f"/proc/{pid}/stat")


def _proc_cpu_s(stat: str) -> float:
    try:
        fields = Path(stat).read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def headless(arm: str, policy: str | None, seconds: float, worker: str | None) -> None:
    """Part 1 with the MPC sequential (``worker`` None) or pipelined in a "thread" or a
    "process"."""
    from lab.deploy.sim import AlmaSim

    sim = AlmaSim(arm, "flat", policy, mpc_thread=worker is not None,
                  mpc_worker=worker or "thread")  # fmt: skip
    sim.install_compiled_mpc()  # time the compiled QP construction
    sim.step(200)  # settle the spawn drop, warm the solvers
    bd = Breakdown()
    instrument(sim, bd)
    wall, sim_s = run_loop(sim, seconds, bd)
    sim.close()
    state = "diverged" if sim.diverged else ("fallen" if sim.fallen else "standing")
    part, how = {
        None: ("1a", "sequential (the experiments')"),
        "thread": ("1b", "MPC in its own thread (the app's)"),
        "process": ("1c", "MPC in its own process (app.py --mpc-worker process)"),
    }[worker]
    print(
        f"{part}. headless, no streaming, {how}: {sim_s:.1f} s "
        f"simulated in {wall:.2f} s wall = real-time factor {sim_s / wall:.2f} (floor: 3); "
        f"robot {state} at the end"
    )
    print_breakdown(bd, wall, sim_s)
    if worker is not None:
        solve = bd.side.get("MPC solve (worker)", 0.0)
        print(f"    the {worker} solved for {1e3 * solve / sim_s:.1f} ms / sim s beside the loop")


def streamed(arm: str, policy: str | None, seconds: float, compare: str | None = None) -> None:
    """Part 2 (one robot), or 2b with compare mode's second robot running ``compare``."""
    from lab.app.viewer import LabViewer, ViewerConfig

    cfg = ViewerConfig(host="127.0.0.1", port=free_port(), arm=arm, policy=policy or "stand",
                       compare=compare or "")  # fmt: skip
    viewer = LabViewer(cfg)
    try:
        sim, twin = viewer.sim, viewer.twin
        for s in viewer.sims():
            s.install_compiled_mpc()
            s.step(200)
        bd = Breakdown()
        instrument(sim, bd)

        def per_frame(f: int) -> None:
            t = time.perf_counter()
            viewer._stream()
            if f % 3 == 0:
                viewer.plots.update(viewer.sim, viewer.twin)
            bd.add("streaming to viser (poses, arrows, plots)", time.perf_counter() - t)

        wall, sim_s = run_loop(sim, seconds, bd, per_frame, twin)
        what = "one robot" if twin is None else f"two robots ({policy} and {compare})"
        print(
            f"{'2' if twin is None else '2b'}. with the viewer's streaming (a frame every "
            f"{round(1 / FPS / 0.005)} physics steps, no client), {what}: real-time factor "
            f"{sim_s / wall:.2f}"
        )
        print_breakdown(bd, wall, sim_s)
    finally:
        for s in viewer.sims():
            s.close()
        viewer.server.stop()


def physics_layouts(arm: str, steps: int = 2000) -> None:
    """Part 2c: the physics alone (MuJoCo ``mj_step``, both robots standing at the spawn
    pose, zero torques) for compare mode's two layouts: two models stepped in lockstep
    (what the app does: each robot is an ``AlmaSim``) against one model holding both
    robots (the second attached 3 m aside with ``MjSpec``)."""
    import mujoco

    from lab.robot import build_alma
    from lab.robot.mujoco_model import stand_qpos, to_mjcf

    desc = build_alma(arm)
    xml = to_mjcf(desc, None)
    m1 = mujoco.MjSpec.from_string(xml).compile()
    both = mujoco.MjSpec.from_string(xml)
    other = mujoco.MjSpec.from_string(xml)
    both.worldbody.add_frame(pos=[0.0, 3.0, 0.0]).attach_body(other.body(desc.root.name), "b_", "")
    m2 = both.compile()
    q = stand_qpos(desc)
    datas = [mujoco.MjData(m1), mujoco.MjData(m1)]
    for d in datas:
        d.qpos[:] = q
    d2 = mujoco.MjData(m2)
    d2.qpos[:] = np.concatenate([q, q])
    t0 = time.perf_counter()
    for _ in range(steps):
        for d in datas:
            mujoco.mj_step(m1, d)
    two_models = (time.perf_counter() - t0) / steps
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m2, d2)
    one_model = (time.perf_counter() - t0) / steps
    print(
        f"2c. physics of two robots, {steps} steps: two models in lockstep "
        f"{1e3 * two_models:.3f} ms/step, one model with both {1e3 * one_model:.3f} ms/step"
    )


def with_browsers(arm: str, policy: str | None, window: float) -> None:
    if not CHROMIUM.is_file():
        print(f"3./4. skipped: {CHROMIUM} not found (apt-get install chromium)")
        return
    from playwright.sync_api import sync_playwright

    from lab.app.viewer import LabViewer, ViewerConfig

    port = free_port()
    viewer = LabViewer(ViewerConfig(host="127.0.0.1", port=port, arm=arm, policy=policy or "stand"))
    thread = threading.Thread(target=viewer.loop, daemon=True)
    thread.start()
    pw = sync_playwright().start()
    try:
        t = time.perf_counter()
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
        )
        launch_s = time.perf_counter() - t

        def measure(label: str) -> tuple[float, float]:
            time.sleep(1.0)  # let a new page settle
            loop_tid = thread.native_id or 0
            sim_t0, t0 = viewer.sim.time, time.perf_counter()
            pid = viewer.sim.mpc_pid
            cpu0, loop0, mpc0 = time.process_time(), thread_cpu_s(loop_tid), process_cpu_s(pid)
            time.sleep(window)
            wall = time.perf_counter() - t0
            cpu, loop = time.process_time() - cpu0, thread_cpu_s(loop_tid) - loop0
            mpc = process_cpu_s(pid) - mpc0
            sim_s = viewer.sim.time - sim_t0
            print(
                f"    {label:<8} {cpu / wall:9.2f} {loop / wall:10.2f} {(cpu - loop) / wall:11.2f} "
                f"{mpc / wall:9.2f} {sim_s / wall:9.2f}"
            )
            return cpu / wall, (cpu - loop) / wall

        print(
            f"3. server CPU with clients connected (the paced app loop, {window:.0f} s windows; "
            "one chromium, one page per client)"
        )
        print(
            f"    {'clients':<8} {'process':>9} {'sim loop':>10} {'viser I/O':>11} {'MPC proc':>9}"
            f" {'loop RTF':>9}"
            "   (CPU s per wall s)"
        )
        cpu = [measure("0")]
        loads: list[tuple[float, float]] = []
        for n in (1, 2):
            page = browser.new_page(viewport={"width": 1024, "height": 640})
            known = set(viewer.server.get_clients())
            t0 = time.perf_counter()
            page.goto(f"http://127.0.0.1:{port}")
            page.get_by_role("button", name="Reset").wait_for(timeout=60_000)
            gui_s = time.perf_counter() - t0
            while not set(viewer.server.get_clients()) - known:
                time.sleep(0.02)
            (cid,) = set(viewer.server.get_clients()) - known
            viewer.server.get_clients()[cid].get_render(240, 320, timeout=120)
            loads.append((gui_s, time.perf_counter() - t0))
            cpu.append(measure(str(n)))
        print(
            f"    per client: process {cpu[1][0] - cpu[0][0]:+.2f} / {cpu[2][0] - cpu[1][0]:+.2f}, "
            f"viser I/O threads {cpu[1][1] - cpu[0][1]:+.2f} / {cpu[2][1] - cpu[1][1]:+.2f} "
            "CPU s / wall s (first / second client)\n"
            "    (the browsers share the cores with the server: a starved paced loop simulates\n"
            "    less and so spends less)"
        )
        print(
            f"4. headless chromium (software WebGL): launch {launch_s:.1f} s; page.goto -> GUI "
            f"up {loads[0][0]:.1f} s, -> first rendered frame {loads[0][1]:.1f} s (second "
            f"page, one already drawing: {loads[1][0]:.1f} s / {loads[1][1]:.1f} s)"
        )
        browser.close()
    finally:
        viewer.running = False
        thread.join(10.0)
        pw.stop()
        viewer.sim.close()
        viewer.server.stop()


def first_frame(arm: str, policy: str | None, scene: str) -> None:
    """Part 4b: a fresh server on ``scene`` and a fresh chromium page: ``page.goto`` to
    the first rendered frame (``client.get_render`` returns once the browser drew one)."""
    if not CHROMIUM.is_file():
        return
    from playwright.sync_api import sync_playwright

    from lab.app.viewer import LabViewer, ViewerConfig

    port = free_port()
    viewer = LabViewer(ViewerConfig(host="127.0.0.1", port=port, arm=arm, scene=scene,
                                    policy=policy or "stand"))  # fmt: skip
    thread = threading.Thread(target=viewer.loop, daemon=True)
    thread.start()
    pw = sync_playwright().start()
    try:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True,
                                     args=CHROMIUM_ARGS)  # fmt: skip
        page = browser.new_page(viewport={"width": 1024, "height": 640})
        page.add_init_script(robot_probe(viewer))
        t0 = time.perf_counter()
        page.goto(f"http://127.0.0.1:{port}")
        robot_s = first_draw_s(page, timeout=120)
        while not viewer.server.get_clients():
            time.sleep(0.01)
        client = next(iter(viewer.server.get_clients().values()))
        client.get_render(240, 320, timeout=120)
        drawn = time.perf_counter() - t0
        probe = page.evaluate("() => window.__almaDraw")
        print(
            f"4b. {scene}: the page drew the robot {robot_s:.2f} s after navigation start "
            f"({int(probe['max'])} triangles a frame); first server-side render back "
            f"{drawn:.1f} s after page.goto"
        )
        browser.close()
    finally:
        viewer.running = False
        thread.join(10.0)
        pw.stop()
        viewer.sim.close()
        viewer.server.stop()


@dataclass
class AppBenchArgs:
    """Benchmark: the app's live loop, headless and in the browser (prints figures)."""

    arm: str = "heavy"  # arm configuration
    policy: str = ""  # policy name ('': the newest snapshot)
    seconds: float = 10.0  # simulated seconds, parts 1-2
    window: float = 6.0  # CPU window per client count (s)
    browser: bool = True  # run parts 3 and 4 (--no-browser skips them)
    compare: str = "no_wrench"  # part 2b's second robot ("" skips 2b and 2c)
    first_frame_scenes: tuple[str, ...] = ("flat", "curriculum")  # part 4b's scenes


def main() -> None:
    args = tyro.cli(AppBenchArgs)
    import torch

    torch.set_num_threads(1)  # as in training: the other core is busy
    from lab.deploy.sim import AlmaSim

    policy = args.policy or newest_policy()
    if policy == AlmaSim.STAND:
        policy = None
    load = os.getloadavg()
    print(
        f"app loop: arm {args.arm}, flat, policy {policy or AlmaSim.STAND}; "
        f"load average {load[0]:.2f} on {os.cpu_count()} CPUs"
    )
    t0 = time.perf_counter()
    try:
        for worker in (None, "thread", "process"):
            headless(args.arm, policy, args.seconds, worker)
        streamed(args.arm, policy, args.seconds)
        if args.compare:
            streamed(args.arm, policy, args.seconds, args.compare)
            physics_layouts(args.arm)
        if args.browser:
            with_browsers(args.arm, policy, args.window)
            for scene in args.first_frame_scenes:
                first_frame(args.arm, policy, scene)
    except ValueError as e:  # an unknown --arm / --policy: say what is allowed
        raise SystemExit(f"error: {e}") from None
    print(f"total {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
