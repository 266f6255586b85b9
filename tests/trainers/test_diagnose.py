"""``torchrl-falcon diagnose``: greedy play of a finished run, counted."""
import pytest

from torchrl_falcon.cli import main
from torchrl_falcon.trainers.diagnose import diagnose
from torchrl_falcon.trainers.sweep import run_one

TINY = ["progress=false", "logging.figures=false", "threads=1"]


def _train(out, *overrides):
    run_one([*overrides, *TINY, f"out={out}"], verbose=False)
    return out


@pytest.fixture(scope="module")
def minefield_run(tmp_path_factory):
    # simultaneous moves: every vehicle acts each step, so each failure is counted once, on its mover
    return _train(tmp_path_factory.mktemp("mf") / "run", "learner.params=lab", "env.move_order=simultaneous",
                  "agents=3", "trials=20", "seeds=2", "window=10")


def _details_within_parents(counts):
    for key, value in counts.items():
        if ": " in key:
            parent = key.rsplit(": ", 1)[0]
            assert 0 <= value <= counts[parent], key


def test_minefield_counts_agree_with_the_trial_metrics(minefield_run):
    d = diagnose(minefield_run, trials=4, seed=3)
    c, n, k = d.counts, 2, 3
    assert c["trials"] == 4 * n and d.trials == 4
    assert set(d.metrics) >= {"success", "mine", "collision", "timeout"} and d.metrics["success"].shape == (n,)
    vehicles = 4 * k  # per field: each trial's vehicles
    for metric, count in (("mine", "mine hits"), ("collision", "collisions"), ("timeout", "time-outs")):
        assert round(float(d.metrics[metric].sum()) * vehicles) == c[count], metric
    assert c["time-outs"] == (c["time-outs: stopped next to the target"] + c["time-outs: stopped 2 cells away"]
                              + c["time-outs: stopped farther"])
    _details_within_parents(c)
    assert c["agent-steps"] > 0 and "agent-steps: every allowed move tied on Q" in c
    moves = [key for key in c if key.startswith("agent-steps: the greedy move was ")]
    assert len(moves) == 5 and sum(c[key] for key in moves) == c["agent-steps"]
    table = d.table()
    assert "| success |" in table and "| mine hits |" in table and "run 1" in table


def test_an_untrained_team_reads_the_uncommitted_node(tmp_path):
    # the default set reads a move's Q only from a node that passes the state's vigilance
    run = _train(tmp_path / "run", "agents=2", "trials=1", "seeds=2", "window=1")
    c = diagnose(run, trials=2).counts
    assert c["agent-steps: the greedy move's Q read from the uncommitted node (never learned there)"] > 0


def test_the_same_seed_gives_the_same_diagnosis(minefield_run):
    a, b = diagnose(minefield_run, trials=2, seed=5), diagnose(minefield_run, trials=2, seed=5)
    assert a.counts == b.counts and a.table() == b.table()


def test_pursuit_failed_trials_partition(tmp_path):
    run = _train(tmp_path / "run", "env=pursuit", "trials=4", "seeds=2", "window=2")
    d = diagnose(run, trials=3)
    c = d.counts
    assert c["failed trials"] == round(6 - float(d.metrics["success"].sum()) * 3)
    assert c["failed trials"] == c["failed trials: collision"] + c["failed trials: escape"] + c["failed trials: time-out"]
    _details_within_parents(c)


def test_a_random_learner_has_no_values_to_tie(tmp_path):
    run = _train(tmp_path / "run", "learner=random", "agents=2", "trials=2", "seeds=2", "window=1")
    c = diagnose(run, trials=2).counts
    assert c["agent-steps"] > 0 and not any("tied" in key for key in c)


def test_a_gym_run_reports_its_return(tmp_path):
    pytest.importorskip("gymnasium")
    run = _train(tmp_path / "run", "env=gym:CartPole-v1", "trials=2", "seeds=2", "window=1")
    d = diagnose(run, trials=2)
    assert set(d.metrics) == {"return", "steps"} and bool((d.metrics["return"] >= 1).all())
    assert d.counts["agent-steps"] == round(float(d.metrics["steps"].sum()) * 2)


def test_cli_writes_the_table_and_rejects_bad_input(minefield_run, tmp_path, capsys):
    out = tmp_path / "d.md"
    assert main(["diagnose", str(minefield_run), "--trials", "2", "--out", str(out)]) == 0
    assert out.read_text().startswith("# Greedy play of") and "| metric |" in capsys.readouterr().out
    assert main(["diagnose", str(minefield_run), "--trials", "0"]) == 2
    assert "trials=0 must be an int >= 1" in capsys.readouterr().err
    assert main(["diagnose", str(tmp_path / "none")]) == 2
    assert "holds no config.json" in capsys.readouterr().err
