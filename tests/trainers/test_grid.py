"""torchrl-falcon sweep: a grid of experiments on the local and the Ray backends."""
import csv

import pytest

from torchrl_falcon.cli import main
from torchrl_falcon.trainers.grid import TIMINGS, cells, parse_grid, run_grid

BASE = ["learner.params=lab", "trials=4", "window=2", "seeds=2", "progress=false", "logging.figures=false",
        "threads=1", "env.max_steps=10"]
GRID = {"agents": ["1", "2"], "reward": ["immediate", "delayed"]}


def _rows(path):
    with open(path / "summary.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMINGS} for row in csv.DictReader(f)]


def test_grid_parsing_and_cells():
    assert cells(parse_grid(["agents=1,4", "seed=0"])) == [{"agents": "1", "seed": "0"}, {"agents": "4", "seed": "0"}]
    for bad, message in (("agents", "KEY=V1,V2"), ("agents=1,,2", "non-empty"), ("out=a,b", "folder")):
        with pytest.raises(ValueError, match=message):
            parse_grid([bad])
    with pytest.raises(ValueError, match="twice"):
        parse_grid(["agents=1", "agents=2"])


def test_local_grid_writes_one_row_per_cell_and_reuses_finished_cells(tmp_path):
    rows = run_grid(BASE, GRID, tmp_path)
    assert [(r["agents"], r["reward"]) for r in rows] == [("1", "immediate"), ("1", "delayed"), ("2", "immediate"),
                                                          ("2", "delayed")]
    assert all(r["trials"] == 4 and 0 <= r["success"] <= 1 and r["nodes"] > 0 for r in rows)
    header = (tmp_path / "summary.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["agents", "reward"] and "success" in header
    stamp = (tmp_path / "agents=2,reward=delayed" / "summary.json").stat().st_mtime_ns
    again = run_grid(BASE, GRID, tmp_path)  # every cell finished: reused, not rerun
    assert (tmp_path / "agents=2,reward=delayed" / "summary.json").stat().st_mtime_ns == stamp
    assert [r["wall_time_s"] for r in again] == [r["wall_time_s"] for r in rows]


def test_ray_backend_gives_the_local_metrics(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    run_grid(BASE, GRID, tmp_path / "local")
    monkeypatch.setenv("RAY_worker_niceness", "0")  # as run_grid's own local Ray: beside the other tests
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        run_grid(BASE, GRID, tmp_path / "ray", backend="ray")
    finally:
        ray.shutdown()
    assert _rows(tmp_path / "ray") == _rows(tmp_path / "local")


def test_sweep_cli(tmp_path, capsys):
    assert main(["sweep", *BASE, "--grid", "agents=1,2", f"out={tmp_path}"]) == 0
    assert "agents=2: success" in capsys.readouterr().out
    assert len(_rows(tmp_path)) == 2
    assert main(["sweep", *BASE, "--grid", "agents=1"]) == 2
    assert "sweep needs out=DIR" in capsys.readouterr().err
    assert main(["sweep", *BASE, "--grid", "agents=1", "--backend", "local", f"out={tmp_path}", "resume=x"]) == 2
    assert main(["sweep", *BASE, "--grid", "env.no_such_option=1", f"out={tmp_path / 'bad'}"]) == 2
    assert "unknown option 'env.no_such_option'" in capsys.readouterr().err
