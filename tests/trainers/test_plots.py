"""The curves CSV of several run folders (``plots.write_curves`` / ``read_curves``)."""
from __future__ import annotations

import csv

import pytest

from torchrl_falcon.trainers.plots import read_curves, write_curves


def run(tmp_path, name: str, text: str):
    (tmp_path / name).mkdir()
    (tmp_path / name / "metrics.csv").write_text(text)
    return tmp_path / name


def test_runs_with_different_columns_share_one_csv(tmp_path):
    """A run that logs no nodes (RPROP) has empty cells there, and reads back without them."""
    falcon = run(tmp_path, "f", "trial,success,nodes\n100,0.25,12\n200,0.5,14\n")
    rprop = run(tmp_path, "r", "trial,success\n100,0.0\n")
    out = tmp_path / "curves.csv"
    write_curves(out, {"td_falcon": falcon, "rprop": rprop}, key="learner")
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    assert rows == [["learner", "trial", "success", "nodes"], ["td_falcon", "100.0", "0.25", "12.0"],
                    ["td_falcon", "200.0", "0.5", "14.0"], ["rprop", "100.0", "0.0", ""]]
    assert read_curves(out, key="learner") == {"td_falcon": {"trial": [100.0, 200.0], "success": [0.25, 0.5],
                                                             "nodes": [12.0, 14.0]},
                                               "rprop": {"trial": [100.0], "success": [0.0]}}


def test_a_curves_csv_without_its_key_is_refused(tmp_path):
    out = tmp_path / "curves.csv"
    write_curves(out, {"cat": run(tmp_path, "c", "trial,success\n100,0.5\n")}, key="state")
    with pytest.raises(ValueError, match="no 'learner' column"):
        read_curves(out, key="learner")
