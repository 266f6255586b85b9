"""``torchrl-falcon compare``: two runs of the same seeds, paired seed by seed."""
from __future__ import annotations

import pytest
import torch

from torchrl_falcon.cli import main
from torchrl_falcon.trainers.compare import compare_runs, paired, report
from torchrl_falcon.trainers.sweep import run_one

torch.set_num_threads(1)


def test_paired_difference_seed_by_seed_and_refused_windows():
    """The paired difference is taken seed by seed; windows that are not whole, or not yet
    recorded in both runs, are refused with the value named."""
    a = torch.tensor([[0.0, 1.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    b = torch.tensor([[1.0, 1.0, 0.0, 1.0], [1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, float("nan")]])
    rows = paired(a, b, 2, [2])
    assert rows[0]["diff"] == pytest.approx(0.5 / 3) and (rows[0]["above"], rows[0]["level"], rows[0]["below"]) == (1, 2, 0)
    assert rows[0]["a"] == pytest.approx(1.5 / 3) and rows[0]["diff_std"] > 0
    with pytest.raises(ValueError, match="window end 3"):
        paired(a, b, 2, [3])
    with pytest.raises(ValueError, match="window end 6 is past"):
        paired(a, b, 2, [6])
    c = b.clone()
    c[2, 2:] = float("nan")  # a whole window missing in one seed is refused
    with pytest.raises(ValueError, match="not complete"):
        paired(a, c, 2, [4])
    text = report("ra", "rb", "success", rows, dict(seed=0, seeds=3), "cmd")
    assert "| 2 | 50.0% ± 40.8% | 66.7% ± 47.1% | +16.7 ± 23.6 pts | 1 / 2 / 0 |" in text


def test_compare_two_runs_from_the_command_line(tmp_path, capsys):
    base = ["config=minefield_lab", "agents=1", "trials=4", "seeds=2", "window=2", "progress=false",
            "logging.figures=false", "threads=1"]
    run_one(base + [f"out={tmp_path / 'a'}"], verbose=False)
    run_one(base + ["learner.initial_q=0.0", f"out={tmp_path / 'b'}"], verbose=False)
    run_one(base + ["seed=5", f"out={tmp_path / 'c'}"], verbose=False)
    text = compare_runs(tmp_path / "a", tmp_path / "a")
    assert "| 2 |" in text and "| 4 |" in text and "+0.0 ± 0.0 pts | 0 / 2 / 0 |" in text  # a run against itself
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--metric", "nodes", "--windows", "4",
                 "--out", str(tmp_path / "cmp.md")]) == 0
    out = capsys.readouterr().out
    assert "`nodes`, seed by seed" in out and "| 4 |" in out and (tmp_path / "cmp.md").read_text() == out
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "c")]) == 2
    assert "different seeds" in capsys.readouterr().err
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--metric", "speed"]) == 2
    assert "metric='speed' is not recorded" in capsys.readouterr().err
