"""The commit a run records: a run log appended by an evaluation leaves it clean."""

from lab.paths import changes_code


def test_run_logs_do_not_make_the_tree_dirty():
    assert not changes_code("")
    assert not changes_code(" M policies/runs/teacher_push_s0/evals.csv\n")
    assert not changes_code(" M policies/runs/a/progress.csv\n M policies/runs/b/evals.csv\n")
    assert changes_code(" M lab/control/mpc/config.py\n")
    assert changes_code(" M policies/runs/a/evals.csv\n M README.md\n")
    assert changes_code(" M policies/runs/a/latest.pt\n")  # a checkpoint is not a log
    assert changes_code(" M policies/evals.csv\n")  # only a run's own log
    assert changes_code("R  policies/runs/a/evals.csv -> lab/x.py\n")


def _tree(root, files: dict[str, str]) -> None:
    for rel, text in files.items():
        f = root / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)


def test_the_loop_code_changes_with_the_loop_and_only_with_it(tmp_path, monkeypatch):
    """``loop_code`` hashes what the deployed loop runs: an edit to the MPC, a scene or the
    fitted base model changes it; one to the viewer, a benchmark, the reporting or a
    non-Python file under ``lab/`` does not. From the working tree and from a commit it
    is the same hash."""
    import subprocess

    import lab.paths as P

    _tree(tmp_path, {
        "lab/control/mpc/config.py": "A = 1\n", "lab/app/viewer.py": "V = 1\n",
        "lab/bench/mpc.py": "B = 1\n", "lab/eval/soak.py": "S = 1\n",
        "lab/eval/tables.py": "T = 1\n", "lab/notes.md": "x\n",
        "scenes/rough.toml": "a = 1\n", "policies/base_model.json": "{}\n",
    })  # fmt: skip
    monkeypatch.setattr(P, "REPO", tmp_path)
    h0 = P.loop_code()
    for rel in ("lab/app/viewer.py", "lab/bench/mpc.py", "lab/eval/tables.py", "lab/notes.md"):
        (tmp_path / rel).write_text("changed\n")
        assert P.loop_code() == h0, rel
    for rel in ("lab/control/mpc/config.py", "lab/eval/soak.py", "scenes/rough.toml",
                "policies/base_model.json"):  # fmt: skip
        before = P.loop_code()
        (tmp_path / rel).write_text((tmp_path / rel).read_text() + "# edit\n")
        assert P.loop_code() != before, rel
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-C", str(tmp_path)]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "-A"], check=True)
    subprocess.run([*git, "commit", "-qm", "c"], check=True)
    assert P.loop_code("HEAD") == P.loop_code()
    assert P.loop_code("0" * 40) == "unknown"
