"""Data-parallel training: torchrun's variables, the ranks' agreement checks on a gloo
group, and a two-process training run that ends with identical weights on both ranks."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from torch.multiprocessing.spawn import spawn

from lab.learning.distributed import RANK_SEED_STRIDE, World

REPO = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_world_reads_torchrun_variables_and_names_a_bad_one(monkeypatch):
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(name, raising=False)
    alone = World.from_env()
    assert (alone.rank, alone.size, alone.distributed, alone.is_main) == (0, 1, False, True)
    assert alone.seed_of(7) == 7
    monkeypatch.setenv("WORLD_SIZE", "4")
    monkeypatch.setenv("RANK", "3")
    monkeypatch.setenv("LOCAL_RANK", "1")
    w = World.from_env()
    assert (w.rank, w.size, w.local_rank, w.distributed, w.is_main) == (3, 4, 1, True, False)
    assert w.seed_of(7) == 7 + 3 * RANK_SEED_STRIDE
    assert w.device("cuda") == "cuda:1" and w.device("cpu") == "cpu"
    with pytest.raises(ValueError, match="device must be"):
        w.device("tpu")
    monkeypatch.setenv("RANK", "4")
    with pytest.raises(ValueError, match=r"RANK must be in \[0, WORLD_SIZE=4\), got 4"):
        World.from_env()
    monkeypatch.setenv("RANK", "two")
    with pytest.raises(ValueError, match="RANK must be an integer, got 'two'"):
        World.from_env()


def _rank_main(rank: int, init_file: str, out: dict) -> None:
    from lab.learning import distributed as dist

    torch.distributed.init_process_group(
        "gloo", init_method=f"file://{init_file}", rank=rank, world_size=2
    )
    same = torch.nn.Linear(3, 2)
    torch.nn.init.constant_(same.weight, 0.5)
    torch.nn.init.constant_(same.bias, -1.0)
    apart = torch.nn.Linear(3, 2)
    torch.nn.init.constant_(apart.weight, 0.5)
    torch.nn.init.constant_(apart.bias, -1.0)
    with torch.no_grad():
        apart.weight[1, 2] += 0.25 * rank  # one element differs by 0.25
    out[rank] = (
        dist.weight_spread([same]),
        dist.weight_spread([same, apart]),
        dist.gather_floats(10.0 + rank),
        dist.agree(rank == 1),
        dist.agree(False),
    )
    dist.shutdown()


def test_rank_checks_on_a_gloo_group(tmp_path):
    with mp.Manager() as manager:
        out = manager.dict()
        spawn(_rank_main, args=(str(tmp_path / "init"), out), nprocs=2, join=True)
        results = dict(out)
    for rank in (0, 1):
        same, apart, gathered, any_true, none_true = results[rank]
        assert same == 0.0
        assert apart == pytest.approx(0.25)
        assert gathered == [10.0, 11.0]
        assert any_true is True  # rank 1's True reaches rank 0
        assert none_true is False


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("torchrun") is None, reason="torchrun is not on PATH")
def test_torchrun_two_ranks_train_in_step_and_resume(tmp_path):
    """2 processes x 2 iterations of the teacher on CPU (gloo): the checkpoint records two
    ranks whose weights and normalisers agree exactly while their rollouts differ (own
    seeds), rank 0 alone wrote the files, and the same command resumes."""
    policies, logs = tmp_path / "policies", tmp_path / "logs"
    num_envs, steps = 8, 8

    def run(iterations: int) -> None:
        port = _free_port()
        cmd = [
            "torchrun", "--nproc-per-node", "2", "--master-port", str(port),
            "-m", "lab.train", "teacher", "--run-name", "ddp",
            "--num-envs", str(num_envs), "--steps-per-env", str(steps),
            "--iterations", str(iterations), "--save-interval", "1", "--terrain", "plane",
            "--policies-dir", str(policies), "--log-dir", str(logs),
        ]  # fmt: skip
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]

    run(2)
    run_dir = policies / "ddp"
    saved = torch.load(run_dir / "latest.pt", weights_only=False, map_location="cpu")
    ranks = saved["infos"]["ranks"]
    assert saved["iter"] == 1
    assert ranks["world_size"] == 2
    assert ranks["weight_spread"] == 0.0
    sums = ranks["rollout_reward_sum"]
    assert len(sums) == 2 and all(map(torch.isfinite, torch.tensor(sums)))
    assert sums[0] != sums[1]  # each rank stepped its own envs
    assert saved["infos"]["env_steps"] == 2 * 2 * num_envs * steps
    rows = (run_dir / "progress.csv").read_text().strip().splitlines()
    assert [r.split(",")[:2] for r in rows[1:]] == [["1", "128"], ["2", "256"]]
    config = (run_dir / "config.json").read_text()
    assert '"world_size": 2' in config and "torchrun --nproc-per-node 2" in config
    assert sorted(p.name for p in run_dir.iterdir()) == ["config.json", "latest.pt", "progress.csv"]

    run(3)  # the same command, one more iteration: resumes
    resumed = torch.load(run_dir / "latest.pt", weights_only=False, map_location="cpu")
    assert resumed["iter"] == 2 and resumed["infos"]["ranks"]["weight_spread"] == 0.0
    rows = (run_dir / "progress.csv").read_text().strip().splitlines()
    assert [r.split(",")[:2] for r in rows[1:]] == [["1", "128"], ["2", "256"], ["3", "384"]]
    w0 = saved["actor_state_dict"]
    w1 = resumed["actor_state_dict"]
    assert any(not torch.equal(w0[k], w1[k]) for k in w0)  # the third iteration learned


def test_train_runs_alone_without_a_process_group():
    """A plain run never creates a process group (no torchrun variables)."""
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    code = (
        "from lab.learning.distributed import World, weight_spread, agree;"
        "import torch; w = World.from_env();"
        "print(w.size, weight_spread([torch.nn.Linear(2, 2)]), agree(True),"
        " torch.distributed.is_initialized())"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "0.0", "True", "False"]
