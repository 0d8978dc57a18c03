"""Where the repository keeps things: the one module that knows the layout on disk.

REPO              the repository root (the directory holding ``lab/``)
POLICIES_DIR      shipped policies and ``manifest.json``
RUNS_DIR          training runs, one directory each (``config.json``, checkpoints, logs)
SCENES_DIR        scene descriptions, ``*.toml``
BASE_MODEL_PATH   the MPC's fitted base model (``lab.eval.fit_base_model`` writes it)
RESULTS_DIR       the experiments' results and ``REPORT.md``
QUICK_RESULTS_DIR where a quick run of the experiments writes (git-ignored, never RESULTS_DIR)
jit_cache()       compiled CasADi functions, in the user's own cache directory
git_commit()      the commit the code runs from
loop_code()       a hash of the code and data the deployed loop runs (``LOOP_SOURCES``)
"""

from __future__ import annotations

import hashlib
import os
import subprocess
from collections.abc import Callable
from pathlib import Path

REPO: Path = Path(__file__).resolve().parents[1]
POLICIES_DIR: Path = REPO / "policies"
RUNS_DIR: Path = POLICIES_DIR / "runs"
SCENES_DIR: Path = REPO / "scenes"
BASE_MODEL_PATH: Path = POLICIES_DIR / "base_model.json"
RESULTS_DIR: Path = REPO / "results"
QUICK_RESULTS_DIR: Path = REPO / "runs" / "experiments_quick"


def jit_cache() -> Path:
    """``$XDG_CACHE_HOME/alma_lab/casadi`` (default ``~/.cache/...``): a directory of the
    user's own, not a shared temporary one whose libraries another user could plant."""
    root = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(root) / "alma_lab" / "casadi"


def git_commit(short: bool = False) -> str:
    """The commit the code runs from (10 hex digits when ``short``), with ``-dirty`` when
    tracked files of the working tree differ from it, the runs' logs aside (``RUN_LOGS``:
    an evaluation appending its row changes no code); "unknown" outside a git checkout."""
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=REPO, capture_output=True, text=True, check=True,
        ).stdout  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return (rev[:10] if short else rev) + ("-dirty" if changes_code(status) else "")


# files a training run or an evaluation appends to: data, not code
RUN_LOGS = ("evals.csv", "progress.csv")


def changes_code(porcelain: str) -> bool:
    """Whether ``git status --porcelain`` output lists a change other than a run log."""
    return any(not _is_run_log(line[3:]) for line in porcelain.splitlines() if line.strip())


def _is_run_log(path: str) -> bool:
    """``policies/runs/<run>/evals.csv`` or ``.../progress.csv`` (a porcelain path)."""
    parts = Path(path.strip('"')).parts
    return len(parts) == 4 and parts[:2] == ("policies", "runs") and parts[3] in RUN_LOGS


# What the deployed loop (``lab.deploy.AlmaSim``, the soaks and the tracking evaluation)
# runs: every module under ``lab/`` but the viewer, the benchmarks, the recordings, the
# experiments, the reporting and this file of locations, plus the scenes and the MPC's
# fitted base model. The
# policies' weights are not in it: a row names its run and checkpoint iteration.
LOOP_SOURCES = ("lab", "scenes", "policies/base_model.json")
_NOT_LOOP = (
    "lab/app/", "lab/bench/", "lab/recording/", "lab/experiments/",
    "lab/eval/tables.py", "lab/eval/students.py", "lab/eval/evals_csv.py",
    "lab/learning/lineage.py", "lab/learning/export.py", "lab/learning/ship.py",
    "lab/paths.py",
)  # fmt: skip


# The experiments' modules that only summarise, judge, plot and report finished jobs: a
# change to them changes no job's result.
_REPORTING = tuple(
    f"lab/experiments/{m}.py"
    for m in ("__main__", "findings", "plotting", "report", "results", "stats")
)


def experiment_code(repo: Path | None = None) -> str:
    """A 10-hex hash (as ``loop_code``) of what an experiment's job computes with: the
    deployed loop's sources and the experiments' modules but those that only report
    (``_REPORTING``), from the working tree at ``repo`` (None: ``REPO``). Two jobs with the
    same hash and arguments ran the same code."""

    def keep(rel: str) -> bool:
        if rel.startswith("lab/experiments/"):
            return rel.endswith(".py") and rel not in _REPORTING
        return _is_loop_file(rel)

    return _digest(_tree_files(LOOP_SOURCES, keep, repo))


def _is_loop_file(rel: str) -> bool:
    if rel.startswith("lab/") and not rel.endswith(".py"):
        return False
    if rel.startswith("scenes/") and not rel.endswith(".toml"):
        return False
    return not rel.startswith(_NOT_LOOP)


def _digest(files: list[tuple[str, bytes]]) -> str:
    h = hashlib.sha1()
    for rel, data in sorted(files):
        h.update(rel.encode() + b"\0" + hashlib.sha1(data).digest())
    return h.hexdigest()[:10]


def _git_show(commit: str, rel: str) -> bytes:
    return subprocess.run(
        ["git", "show", f"{commit}:{rel}"], cwd=REPO, capture_output=True, check=True
    ).stdout


def _tree_files(sources: tuple[str, ...], keep: Callable[[str], bool],
                repo: Path | None = None) -> list[tuple[str, bytes]]:  # fmt: skip
    """``(repository path, bytes)`` of the files of the tree at ``repo`` (None: ``REPO``)
    under ``sources`` that ``keep`` selects."""
    repo = REPO if repo is None else repo
    files = []
    for src in sources:
        root = repo / src
        if not root.exists():
            continue
        paths = [root] if root.is_file() else sorted(root.rglob("*"))
        for f in paths:
            rel = f.relative_to(repo).as_posix()
            if f.is_file() and "__pycache__" not in rel and keep(rel):
                files.append((rel, f.read_bytes()))
    return files


def loop_code(commit: str | None = None) -> str:
    """A 10-hex hash of the deployed loop's sources (``LOOP_SOURCES`` less ``_NOT_LOOP``):
    the SHA-1 over each file's repository path and the SHA-1 of its bytes, in path order.
    Two evaluations with the same hash ran the same loop, whatever else the commits
    between them changed. From the working tree, or (``commit``) from that commit's tree
    through git ("unknown" when git cannot read it)."""
    if commit is None:
        return _digest(_tree_files(LOOP_SOURCES, _is_loop_file))
    try:
        names = subprocess.run(
            ["git", "ls-tree", "-r", "--name-only", commit, "--", *LOOP_SOURCES],
            cwd=REPO, capture_output=True, text=True, check=True,
        ).stdout.split()  # fmt: skip
        files = [(rel, _git_show(commit, rel)) for rel in names if _is_loop_file(rel)]
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return _digest(files)
