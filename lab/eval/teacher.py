"""Success criteria of a locomotion teacher, measured and printed.

    python -m lab.eval.teacher --policy policies/runs/teacher_wrench_s0 [--out report.json]

1. **Rough terrain**: 100 robots, one 20 s episode each, on rough tiles of difficulty
   0.5-1.0 under the wrench generator's training distribution (observed + unobserved,
   the paper's): the share that finishes without a fall. A policy trained with announced
   step pushes (``--step-pushes``) is also run with those pushes added
   (``rough.with_step_pushes``, reported, not judged).
2. **Flat tracking**: commands of 0.1-0.5 m/s in 10 directions (no yaw, no wrench): mean
   |v_cmd - v_xy| over the last 5 of 10 s, per speed.
3. **Gait**: on the same run, how often diagonal feet share their contact state
   (LF~RH, RF~LH) vs lateral pairs (LF~RF): a trot has the first near 1, the second low.
4. **Announced push** (paper Sec. IV-F): standing still, a lateral force (world y, the
   robot faces +x) of 0-300 N in 10 N steps for 1 s from t = 3 s, seen in the wrench
   observation 1 s ahead ("announced"), only when it acts ("reactive") or never
   ("hidden"). A force is withstood if the robot does not fall and its base stays within
   0.15 m of where it stood before the push was announced (t = 2 s, before it shows in
   any prediction horizon) from then until 1 s after the push. We report the largest
   force below which every force is withstood. An announced policy leans towards the
   force before it acts, so measuring from the onset instead (the leaned pose) would
   count that lean against it; that figure is reported too (``..._from_onset``).

5. **Changing commands**: the episodes of criterion 1 with every command changing as the
   arm MPC sends them (``CommandConfig.changing_prob = 1``: new targets every 0.5-4 s,
   ramps, steps, sign changes): no-fall share and mean |c_xy - v_xy|, beside the same
   figures with held commands (reported, not judged).

The criteria are judged by ``criteria``: rough no-fall >= 95 %, mean tracking
error <= 0.1 m/s at every speed, a trot (diagonal contact agreement >= 0.8 and at least
0.3 above the lateral one), announced push >= 150 N and above both unannounced ones
(reactive and hidden). A run's
evaluations are appended to ``policies/runs/<run>/evals.csv`` (``lab.eval.evals_csv``), so
``python -m lab.bench.env --run <run>`` can say when the run first met them.
"""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

from lab.envs.locomotion.config import check_base_inertia, make_env_config
from lab.envs.locomotion.env import LocomotionEnv
from lab.eval.evals_csv import log_evaluation, log_rough
from lab.learning.policy import LoadedPolicy, load_policy

PUSH_KEYS = ("step_pushes", "step_push_force", "step_push_duration", "step_push_lead")


def training_pushes(policy: LoadedPolicy) -> dict:
    """The announced step pushes the policy was trained with (``WrenchConfig``), {} if none."""
    w = (policy.config.get("env") or {}).get("wrench") or {}
    return {k: w[k] for k in PUSH_KEYS if k in w} if w.get("step_pushes") else {}


def make_env(
    terrain: dict | None = None,
    no_unobserved: bool = False,
    wrench: dict | None = None,
    randomization: dict | None = None,
    **kw,
) -> LocomotionEnv:
    """The evaluations' training env (``make_env_config(**kw)``): the full training wrench
    distribution and held commands; ``terrain``, ``wrench`` and ``randomization`` override
    config fields."""
    cfg = make_env_config(**kw)
    for part, over in (
        (cfg.terrain, terrain),
        (cfg.wrench, wrench),
        (cfg.randomization, randomization),
    ):
        for k, v in (over or {}).items():
            setattr(part, k, v)
    cfg.wrench.curriculum = False  # the full training wrench distribution
    if no_unobserved:
        cfg.wrench.unobserved = False
    # held commands (the criteria's); ``rough_survival(changing=True)`` changes them
    cfg.commands.changing_prob = 0.0
    if kw.get("play"):
        cfg.commands.held_time = (1e9, 1e9)
    with contextlib.redirect_stdout(io.StringIO()):
        return LocomotionEnv(cfg)


def rough_survival(
    policy: LoadedPolicy,
    n: int = 100,
    seed: int = 0,
    pushes: dict | None = None,
    changing: bool = False,
    base_inertia: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> dict:
    """No-fall share of ``n`` rough episodes under the generator's wrench distribution,
    plus the announced step pushes ``pushes`` (``WrenchConfig`` fields) if given, with
    U(0, ``base_inertia``) kg m^2 added to the base's roll, pitch and yaw inertia
    (``RandomizationConfig.base_inertia_add``; a carried arm's), and the
    mean velocity tracking error |c_xy - v_xy| over the robots' time standing. Commands
    are held 4-8 s (the rough criterion) or, with ``changing``, all changing as the MPC
    sends them (``CommandConfig.changing_prob = 1``)."""
    env = make_env(
        num_envs=n,
        seed=seed,
        terrain={
            "kinds": ("rough",),
            "num_rows": 5,
            "difficulty_range": (0.5, 1.0),
            "curriculum": False,
        },
        wrench=pushes,
        randomization={"base_inertia_add": tuple(base_inertia)},
    )
    if changing:
        env.cfg.commands.changing_prob = 1.0
        env.commands.reset(np.arange(n))
        env.set_scripted_wrench(None)  # recompute the observation with the new commands
    done_once = np.zeros(n, dtype=bool)
    fell = np.zeros(n, dtype=bool)
    err_sum, err_n = 0.0, 0
    obs = env.get_observations()
    for _ in range(env.max_episode_length):
        cmd = env.command[:, 0:2].copy()
        obs, _, dones, extras = env.step(policy(obs))
        d = dones.numpy() & ~done_once
        fell |= d & ~extras["time_outs"].numpy()
        done_once |= dones.numpy()
        live = ~done_once
        v = env._last_inputs.state.lin_vel_b[:, 0:2]
        err_sum += float(np.linalg.norm(cmd - v, axis=-1)[live].sum())
        err_n += int(live.sum())
    return {
        "episodes": n,
        "difficulty": [0.5, 1.0],
        "no_fall_fraction": float(1.0 - fell.mean()),
        "mean_tracking_error": err_sum / max(err_n, 1),
        "mean_difficulty": float(np.mean(0.5 + 0.5 * env.level / 4)),
        "step_pushes": pushes or {},
        "commands": "changing" if changing else "held",
    }


def flat_tracking(policy: LoadedPolicy, seed: int = 0) -> dict:
    speeds = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    dirs = np.linspace(0.0, 2.0 * np.pi, 10, endpoint=False)
    sp, dr = np.meshgrid(speeds, dirs, indexing="ij")
    n = sp.size
    env = make_env(num_envs=n, seed=seed, play=True, deterministic_spawn=True,
                    terrain={"mode": "plane"}, no_unobserved=True)  # fmt: skip
    env.set_scripted_wrench(lambda t: np.zeros((t.shape[0], 6)), "hidden")
    cmd = np.zeros((n, 3))
    cmd[:, 0], cmd[:, 1] = (sp * np.cos(dr)).ravel(), (sp * np.sin(dr)).ravel()
    env.command[:] = cmd
    obs = env.get_observations()
    steps = round(10.0 / env.dt)
    errs, contacts, fell = [], [], np.zeros(n, dtype=bool)
    for k in range(steps):
        obs, _, dones, extras = env.step(policy(obs))
        fell |= dones.numpy() & ~extras["time_outs"].numpy()
        if k >= steps // 2:
            s = env._last_inputs.state
            errs.append(np.linalg.norm(env.command[:, 0:2] - s.lin_vel_b[:, 0:2], axis=-1))
            contacts.append(s.foot_contact.copy())
    err = np.mean(errs, axis=0).reshape(sp.shape)
    c = np.array(contacts)  # (T, N, 4) LF RF LH RH
    diag = 0.5 * (np.mean(c[..., 0] == c[..., 3]) + np.mean(c[..., 1] == c[..., 2]))
    lateral = np.mean(c[..., 0] == c[..., 1])
    return {
        "speeds": speeds.tolist(),
        "mean_error_per_speed": err.mean(axis=1).round(4).tolist(),
        "max_error_per_speed": err.max(axis=1).round(4).tolist(),
        "falls": int(fell.sum()),
        "diagonal_contact_agreement": float(diag),
        "lateral_contact_agreement": float(lateral),
    }


ANNOUNCE_S = 1.0  # s, how far ahead the announced push shows (the longest horizon is 0.8 s)
PUSH_ON_S, PUSH_OFF_S = 3.0, 4.0  # episode times the lateral push acts between


# where a push comes from: (world axis, sign) of its force; the robot spawns facing +x
PUSH_DIRECTIONS = {"side": (1, 1.0), "front": (0, -1.0), "behind": (0, 1.0)}


def push_env(
    forces: np.ndarray, mode: str, seed: int = 0, direction: str = "side"
) -> LocomotionEnv:
    """One standing robot per force (N) on a plane, pushed from ``PUSH_ON_S`` to
    ``PUSH_OFF_S`` along ``PUSH_DIRECTIONS[direction]`` (``side``: world +y, the paper's
    lateral push; ``front``: -x, against the robot's front; ``behind``: +x) and observing
    it as ``mode`` says (``set_scripted_wrench``)."""
    if direction not in PUSH_DIRECTIONS:
        raise ValueError(f"push direction {direction!r}; valid: {list(PUSH_DIRECTIONS)}")
    axis, sign = PUSH_DIRECTIONS[direction]
    env = make_env(num_envs=forces.size, seed=seed, play=True, deterministic_spawn=True,
                    terrain={"mode": "plane"}, no_unobserved=True)  # fmt: skip
    env.command[:] = 0.0

    def script(t: np.ndarray) -> np.ndarray:
        w = np.zeros((t.shape[0], 6))
        w[:, axis] = np.where((t >= PUSH_ON_S) & (t < PUSH_OFF_S), sign * forces, 0.0)
        return w

    env.set_scripted_wrench(script, mode)
    return env


def announced_push(
    policy: LoadedPolicy, mode: str, forces: np.ndarray, seed: int = 0, direction: str = "side"
) -> dict:
    """Each force of ``forces`` on its own robot (``push_env``); a force is withstood when
    the robot neither falls nor moves more than 0.15 m along the push from where it stood
    before the push showed in any horizon (``..._from_onset``: from where it stood at the
    push's onset)."""
    n = forces.size
    env = push_env(forces, mode, seed, direction)  # raises on an unknown direction
    axis = PUSH_DIRECTIONS[direction][0]
    t0, t1 = PUSH_ON_S, PUSH_OFF_S
    obs = env.get_observations()
    t_ref = t0 - ANNOUNCE_S  # before the push shows in any prediction horizon
    y_ref, y_on = np.zeros(n), np.zeros(n)
    dev, dev_on = np.zeros(n), np.zeros(n)
    fell = np.zeros(n, dtype=bool)
    for _ in range(round((t1 + 1.5) / env.dt)):
        t = env.time.copy()  # the state after this step is at t + dt
        obs, _, dones, extras = env.step(policy(obs))
        fell |= dones.numpy() & ~extras["time_outs"].numpy()
        y = env._last_inputs.state.base_pos_w[:, axis]
        if np.all(np.abs(t + env.dt - t_ref) < 1e-9):
            y_ref = y.copy()
        if np.all(np.abs(t + env.dt - t0) < 1e-9):
            y_on = y.copy()
        if t_ref <= t[0] + env.dt <= t1 + 1.0:
            dev = np.maximum(dev, np.abs(y - y_ref))
        if t0 <= t[0] + env.dt <= t1 + 1.0:
            dev_on = np.maximum(dev_on, np.abs(y - y_on))
    return {
        "mode": mode,
        "direction": direction,
        "max_force_withstood_N": _withstood(forces, ~fell & (dev < 0.15)),
        "max_force_withstood_from_onset_N": _withstood(forces, ~fell & (dev_on < 0.15)),
        "forces": forces.tolist(),
        "fell": fell.tolist(),
        "max_lateral_deviation_m": dev.round(3).tolist(),
        "max_lateral_deviation_from_onset_m": dev_on.round(3).tolist(),
    }


def _withstood(forces: np.ndarray, ok: np.ndarray) -> float:
    """The largest force below which every force is withstood (0 if the first fails)."""
    first_bad = np.flatnonzero(~ok)
    if not first_bad.size:
        return float(forces[-1])
    return float(forces[first_bad[0] - 1]) if first_bad[0] > 0 else 0.0


def criteria(report: dict) -> dict[str, bool]:
    """Which of the success criteria ``report`` (``evaluate``'s output) meets."""
    flat, push = report["flat"], report["push"]
    announced = push["announced"]["max_force_withstood_N"]
    diag, lateral = flat["diagonal_contact_agreement"], flat["lateral_contact_agreement"]
    ok = {
        "rough": report["rough"]["no_fall_fraction"] >= 0.95,
        "tracking": max(flat["mean_error_per_speed"]) <= 0.1,
        "trot": diag >= 0.8 and diag - lateral >= 0.3,
        "push": announced >= 150.0
        and announced > push["hidden"]["max_force_withstood_N"]
        and announced > push["reactive"]["max_force_withstood_N"],
    }
    ok["all"] = all(ok.values())
    return ok


def push_test(policy: LoadedPolicy) -> dict:
    """The three push modes on 0-300 N in 10 N steps (module docstring, criterion 4)."""
    forces = np.arange(0.0, 310.0, 10.0)
    return {m: announced_push(policy, m, forces) for m in ("announced", "reactive", "hidden")}


def evaluate(policy: LoadedPolicy, episodes: int = 100, seed: int = 0) -> dict:
    rough = rough_survival(policy, episodes, seed)
    pushes = training_pushes(policy)
    if pushes:  # trained with step pushes: the same episodes with them as well
        rough["with_step_pushes"] = rough_survival(policy, episodes, seed, pushes)
    changing = rough_survival(policy, episodes, seed, changing=True)
    changing["mean_tracking_error_held"] = rough["mean_tracking_error"]
    changing["no_fall_fraction_held"] = rough["no_fall_fraction"]
    flat = flat_tracking(policy)
    push = push_test(policy)
    report = {"policy": str(policy.path), "rough": rough, "changing": changing, "flat": flat,
              "push": push}  # fmt: skip
    report["criteria"] = criteria(report)
    return report


def _push_line(mode: str, r: dict) -> str:
    ref, onset = r["max_force_withstood_N"], r["max_force_withstood_from_onset_N"]
    return f"push {mode}: withstands {ref:.0f} N (from the onset: {onset:.0f} N)"


@dataclass
class TeacherEvalArgs:
    """Teacher success criteria."""

    policy: str  # a training run directory, checkpoint or shipped policy directory
    out: str = ""  # also write the report as JSON to this file
    episodes: int = 100  # rough-terrain episodes
    seed: int = 0  # seed of the rough-terrain episodes
    log: bool = True  # append to the run's evals.csv
    push_only: bool = False  # only the push test (not logged)
    rough_only: bool = False  # only rough-terrain survival (logged as a row of kind "rough")
    # with --rough-only: U(0, x) kg m^2 added to the base's roll, pitch, yaw inertia per
    # episode (a carried arm's; not logged unless zero)
    base_inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)


def main() -> None:
    args = tyro.cli(TeacherEvalArgs)
    torch.set_num_threads(1)
    try:
        policy = load_policy(args.policy)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    if args.push_only:
        for m, r in push_test(policy).items():
            print(_push_line(m, r))
        return
    if args.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1; got {args.episodes}")
    if any(args.base_inertia) and not args.rough_only:
        raise SystemExit("--base-inertia applies to --rough-only (the survival test alone)")
    try:
        check_base_inertia(args.base_inertia)
    except ValueError as e:
        raise SystemExit(f"--base-inertia: {e}") from None
    if args.rough_only:
        rough = rough_survival(policy, args.episodes, args.seed, base_inertia=args.base_inertia)
        print("rough terrain:", rough)
        plain = not any(args.base_inertia)
        if (
            plain
            and args.seed == 0
            and args.log
            and (logged := log_rough(rough, policy)) is not None
        ):
            print(f"appended to {logged}")
        return
    report = evaluate(policy, args.episodes, args.seed)
    print("rough terrain:", {k: v for k, v in report["rough"].items() if k != "with_step_pushes"})
    if "with_step_pushes" in report["rough"]:
        print("  with step pushes:", report["rough"]["with_step_pushes"]["no_fall_fraction"])
    ch = report["changing"]
    print(
        f"changing commands: no fall {ch['no_fall_fraction']:.2f} "
        f"(held: {ch['no_fall_fraction_held']:.2f}), tracking error "
        f"{ch['mean_tracking_error']:.3f} m/s (held: {ch['mean_tracking_error_held']:.3f})"
    )
    print("flat tracking:", report["flat"])
    for m, r in report["push"].items():
        print(_push_line(m, r))
    print("criteria met:", report["criteria"])
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1))
    if args.seed != 0:
        print("not appended to evals.csv: its rows are for the default seed 0")
    elif args.log:
        logged = log_evaluation(report, policy)
        if logged is not None:
            print(f"appended to {logged}")


if __name__ == "__main__":
    main()
