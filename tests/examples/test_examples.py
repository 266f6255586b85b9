"""Every example runs top to bottom at a tiny size, in a subprocess."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples").glob("*.py"))


def load_example(name, monkeypatch):
    """Import ``examples/{name}.py`` as a module (examples are scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(name, EXAMPLES[0].parent / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)  # dataclasses look their module up while the class is built
    spec.loader.exec_module(module)
    return module


def test_examples_exist():
    assert EXAMPLES


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_tiny_run(script):
    out = subprocess.run([sys.executable, str(script), "--tiny"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "\n|---" in out.stdout  # it printed its markdown results table


def test_minefield_ablation_rows_each_change_their_base(monkeypatch):
    """Every ablation row builds a valid config that differs from its base's, and each base row is the
    Figs. 3-5 run of the same set (so the ablations reuse it)."""
    from torchrl_falcon.trainers.sweep import config_of

    abl, figs = load_example("minefield_ablations", monkeypatch), load_example("minefield_figs3_5", monkeypatch)
    args = abl.Args(trials=1500, base_trials=3000)
    assert {base for _, base, _, _ in abl.ROWS} == set(abl.BASES)
    for name, base, change, _ in abl.ROWS:
        cfg, base_cfg = (config_of(abl.overrides(args, *row[:3])) for row in ((name, base, change), (base, base, [])))
        for c in (cfg, base_cfg):
            c.trainer.trials, c.trainer.out = 0, ""
        assert (cfg == base_cfg) == (name == base), name
    cell = figs.overrides(figs.Args(trials=3000, seeds=10, runs=args.runs + "/minefield_figs3_5"), "rays_keep",
                          "immediate", 4)
    assert config_of(abl.overrides(args, "rays_keep", "rays_keep", [])) == config_of(cell)
    # "none" empties a list the set carries: the row without the kept rays is rays_mean
    from torchrl_falcon.trainers.registry import ENVS, LEARNERS

    def policy_config(cfg):
        env = ENVS["minefield"].make(cfg.env_options, batch_size=1, seed=0, device="cpu")
        return LEARNERS["td_falcon"].cls(env, cfg.learner_options, seed=0).policy.config

    row = next(r for r in abl.ROWS if r[0] == "rays_keep-keep")
    mean = figs.overrides(figs.Args(trials=3000, seeds=10, runs=args.runs), "rays_mean", "immediate", 4)
    assert policy_config(config_of(abl.overrides(args, *row[:3]))) == policy_config(config_of(mean))


def test_figs12_14_writes_every_window_of_every_state(tmp_path, monkeypatch):
    """``figs12_14_curves.csv`` holds each state's logged windows as its run logged them, and the
    figures are drawn from it (they are there after the run folders are gone)."""
    import csv
    import shutil

    from torchrl_falcon.trainers.plots import read_curves, read_metrics

    figs = load_example("pursuit_figs12_14", monkeypatch)
    args = figs.Args(trials=2, seeds=2, window=1, runs=str(tmp_path / "runs"), results=str(tmp_path / "results"),
                     states=("non_cooperative", "cat"), extra=["logging.figures=false", "env.num_predators=3"])
    figs.main(args)
    with open(tmp_path / "results" / "figs12_14_curves.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for state in args.states:
        logged = read_metrics(figs.run_dir(args, state))
        mine = [r for r in rows if r["state"] == state]
        assert [float(r["trial"]) for r in mine] == logged["trial"] == [1.0, 2.0]
        assert [float(r["nodes"]) for r in mine] == logged["nodes"]
    shutil.rmtree(tmp_path / "runs")
    for png in ("fig12_success.png", "fig14_nodes.png"):
        (tmp_path / "results" / png).unlink()
    figs.write_figures(args, read_curves(tmp_path / "results" / "figs12_14_curves.csv", key="state"),
                       tmp_path / "results")
    assert (tmp_path / "results" / "fig14_nodes.png").stat().st_size > 0


def test_figs12_14_turns_variant_runs_its_switches_beside_the_paper_rows(tmp_path, monkeypatch):
    """``--variant turns`` runs every state with the named deviations (the hybrid-reward states
    with the exact team centre), writes its own files and keeps the paper rows beside its own."""
    import csv
    import json

    figs = load_example("pursuit_figs12_14", monkeypatch)
    results = tmp_path / "results"
    common = dict(trials=2, seeds=2, window=1, results=str(results), states=("non_cooperative", "cat"),
                  extra=["logging.figures=false", "env.num_predators=3"])
    paper = figs.Args(runs=str(tmp_path / "paper"), **common)
    figs.main(paper)
    turns = figs.Args(runs=str(tmp_path / "turns"), variant="turns", **common)
    figs.main(turns)
    for state in turns.states:
        cfg = json.loads((figs.run_dir(turns, state) / "config.json").read_text())
        assert cfg["env"]["move_order"] == "turns" and cfg["env"]["prey_policy"] == "stationary"
        assert cfg["learner"]["value_learning"] == "replace" and cfg["learner"]["rho"] == [0.95, 0.9, 0.9]
        assert cfg["env"]["cat_position"] == ("rounded" if state == "non_cooperative" else "mean")
        assert json.loads((figs.run_dir(paper, state) / "config.json").read_text())["env"]["move_order"] == \
            "predators_first"
    for name in ("figs12_14_turns_summary.csv", "figs12_14_turns_curves.csv", "fig12_turns_success.png",
                 "fig14_turns_nodes.png", "figs12_14.md", "fig12_success.png"):
        assert (results / name).exists(), name
    table = (results / "figs12_14_turns.md").read_text()
    rows = [line for line in table.splitlines() if line.startswith(("| paper |", "| turns |"))]
    assert [r.split(" | ")[:2] for r in rows] == [["| paper", s] for s in turns.states] + \
        [["| turns", s] for s in turns.states]
    assert "--variant turns" in table and "env.prey_policy=stationary" in table
    with open(results / "figs12_14_turns_summary.csv", newline="") as f:
        assert [r["state"] for r in csv.DictReader(f)] == list(turns.states)
    assert "env.prey_policy=stationary" not in (results / "figs12_14.md").read_text()
    with pytest.raises(ValueError, match="variant='turn' is not one of"):
        figs.overrides(figs.Args(variant="turn"), "cat")


def test_the_catchable_variants_run_the_stand_in_configs(tmp_path, monkeypatch):
    """``--variant catchable`` of both pursuit scripts runs the named stand-in configs (turns, the
    pausing escape prey, RPROP's pursuit setting) into their own folders and files, and Figs.
    15-16 reuse the Figs. 12-14 CAT run."""
    import json

    figs, rprop = load_example("pursuit_figs12_14", monkeypatch), load_example("pursuit_figs15_16", monkeypatch)
    results = tmp_path / "results"
    common = dict(trials=2, seeds=2, window=1, results=str(results), extra=["logging.figures=false",
                                                                            "env.num_predators=3"])
    a = figs.Args(runs=str(tmp_path / "runs" / "pursuit_figs12_14_catchable"), states=("cat",), variant="catchable",
                  **common)
    figs.main(a)
    cfg = json.loads((figs.run_dir(a, "cat") / "config.json").read_text())
    assert (cfg["env"]["state"], cfg["env"]["move_order"], cfg["env"]["prey_pause"]) == ("cat", "turns", 0.4)
    b = rprop.Args(runs=str(tmp_path / "runs"), variant="catchable", **common)
    assert rprop.run_dir(b, "td_falcon") == figs.run_dir(a, "cat")  # the CAT run is shared
    rprop.main(b)
    cfg = json.loads((rprop.run_dir(b, "rprop") / "config.json").read_text())
    assert cfg["learner"]["name"] == "rprop" and cfg["learner"]["epsilon_decay"] == 0.0004
    assert cfg["env"]["prey_pause"] == 0.4 and cfg["env"]["move_order"] == "turns"
    for name in ("figs12_14_catchable.md", "fig12_catchable_success.png", "figs15_16_catchable.md",
                 "fig15_catchable_success.png", "fig16_catchable_steps.png"):
        assert (results / name).exists(), name
    assert "--variant catchable" in (results / "figs15_16_catchable.md").read_text()
