"""Every example runs top to bottom at a tiny size, in a subprocess."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples").glob("*.py"))


def test_examples_exist():
    assert EXAMPLES


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_tiny_run(script):
    out = subprocess.run([sys.executable, str(script), "--tiny"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "\n|---" in out.stdout  # it printed its markdown results table


def test_offline_fit_tiny_writes_results(tmp_path):
    """``minefield_offline_fit.py --tiny --out DIR`` writes its table and CSV with every method's row."""
    script = EXAMPLES[0].parent / "minefield_offline_fit.py"
    out = subprocess.run([sys.executable, str(script), "--tiny", "--out", str(tmp_path)], capture_output=True,
                         text=True, timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    md, csv_text = (tmp_path / "offline_fit.md").read_text(), (tmp_path / "offline_fit.csv").read_text()
    keys = ["random", "oracle", "sgd_online", "sgd_mb32", "rprop_full", "rprop_mb32", "sgd_full", "dqn_online"]
    rows = [line.split(",")[0] for line in csv_text.splitlines()[1:]]
    assert all(k in rows for k in keys), rows
    assert "| method | updates |" in md and "Machine:" in md
