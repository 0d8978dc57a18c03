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
