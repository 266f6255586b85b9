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


@pytest.mark.parametrize("state,num_predators,size,capture", [("cat", 8, 8, None), ("non_cooperative", 3, 6, 2)])
def test_pursuit_counterfactual_rewards_match_the_env(state, num_predators, size, capture, monkeypatch):
    """The diagnosis's "what each move would earn now" equals the reward the env pays the mover under turns."""
    import torch

    from torchrl_falcon.envs import PursuitEnv
    from torchrl.envs.utils import step_mdp

    from torchrl_falcon.envs.pursuit import COLLISION, SUCCESS, TIMEOUT

    diag = load_example("pursuit_greedy_diagnosis", monkeypatch)
    env = PursuitEnv(num_predators=num_predators, size=size, state=state, prey_policy="stationary",
                     move_order="turns", capture_neighbours=capture, batch_size=[32], seed=3)
    gen = torch.Generator().manual_seed(0)
    td, checked, outcomes = env.reset(), 0, set()
    for _ in range(300):
        pos0, prey0, mask = env._pos.clone(), env._prey.clone(), td["agents", "action_mask"]
        alive = ~td["done"][:, 0]
        cf = diag.counterfactual_rewards(env, pos0, prey0, mask)
        td["agents", "action"] = torch.rand(mask.shape, generator=gen).masked_fill(~mask, -1.0).argmax(-1)
        td = env.step(td)
        mover = td["agents", "mask"] & alive[:, None]
        expect = cf.gather(-1, td["agents", "action"][..., None])[..., 0]
        keep = mover & (td["next", "outcome"] != TIMEOUT)  # a time-out pays 0 whatever the move
        assert torch.allclose(td["next", "agents", "reward"][..., 0][keep], expect[keep])
        checked += int(keep.sum())
        outcomes |= set(td["next", "outcome"][:, 0][alive].tolist())
        td = step_mdp(td)
        if td["done"].all():
            td = env.reset()
    assert checked > 1000
    assert COLLISION in outcomes  # the 0 of a move into a predator was compared
    if capture is not None:
        assert SUCCESS in outcomes  # and the 1 of a capture


def test_pursuit_end_game_moves_classify_a_blocked_predator(monkeypatch):
    """A predator 2 out behind held ring cells is "blocked"; its walk along the ring towards
    the free cell, its stay and its retreat are told apart, and one with the gap next to it is not blocked."""
    import torch

    from torchrl_falcon.envs import PursuitEnv

    diag = load_example("pursuit_greedy_diagnosis", monkeypatch)
    env = PursuitEnv(num_predators=8, size=8, state="cat", prey_policy="stationary", move_order="turns",
                     batch_size=[1], seed=0)
    prey = torch.tensor([[4, 4]])
    ring = [(3, 3), (3, 4), (3, 5), (4, 3), (4, 5), (5, 3), (5, 4)]  # (5, 5) is the gap
    movers = torch.zeros(1, 8, dtype=torch.bool)
    movers[0, 7] = True

    def classify(start, end):
        pos0 = torch.tensor([ring + [start]])
        pos1 = torch.tensor([ring + [end]])
        out = diag.end_game_moves(env, pos0, prey, pos1, movers)
        return {k for k, v in out.items() if v[0, 7]}, {k for k, v in out.items() if v[0, :7].any()}

    # the path to the gap around the held ring: (2, 5) (3, 6) (4, 6) (5, 5)
    assert classify((2, 5), (3, 6)) == ({"blocked", "side", "gap_nearer"}, set())  # 3 moves -> 2
    assert classify((2, 5), (2, 5)) == ({"blocked", "put"}, set())
    assert classify((2, 5), (1, 5)) == ({"blocked", "back", "gap_farther"}, set())  # 3 -> 4
    assert classify((2, 4), (2, 5)) == ({"blocked", "side", "gap_nearer"}, set())  # 4 -> 3
    assert classify((2, 4), (2, 3)) == ({"blocked", "side", "gap_farther"}, set())  # along, the long way round
    assert classify((6, 6), (5, 5)) == (set(), set())  # the gap is a closer cell: not blocked
    # the moves along from (2, 5): onto the free cells at distance 2, never the stay or a held cell
    pos0 = torch.tensor([ring + [(2, 5)]])
    along = diag.moves_along(env, pos0, prey, torch.ones(1, 8, 9, dtype=torch.bool))
    dest = {tuple(c) for c in (pos0[0, 7] + env._board.moves[along[0, 7]]).tolist()}
    assert dest == {(2, 4), (2, 6), (3, 6)}
    out = {tuple(c) for c in (pos0[0, 0] + env._board.moves[along[0, 0]]).tolist()}
    assert out == {(2, 2), (2, 3), (2, 4), (3, 2), (4, 2)}  # from the ring cell (3, 3): its free cells 2 out
    masked = torch.ones(1, 8, 9, dtype=torch.bool)
    masked[0, 7] = False
    assert not diag.moves_along(env, pos0, prey, masked)[0, 7].any()


def test_minefield_diagnosis_counts_partition(tmp_path, monkeypatch):
    """The minefield diagnosis's sub-counts partition their parent counts and never exceed them."""
    from torchrl_falcon.trainers.sweep import run_one

    diag = load_example("minefield_greedy_diagnosis", monkeypatch)
    run = tmp_path / "run"
    run_one(["config=minefield_immediate", "learner.params=lab", "agents=2", "trials=20", "seeds=2", "window=10", "progress=false",
             "logging.figures=false", f"out={run}"], verbose=False)
    c = diag.diagnose(run, 5)
    closer = "steps with a move closer and no mine on its sonar ray"
    beaten = c[f"{closer}: another move's Q above every such move"]
    assert c[f"{closer}: outranked by the uncommitted node"] + c[f"{closer}: outranked by a learned node"] == beaten
    assert beaten > 0  # the untrained vehicles are outranked somewhere, so the split was exercised
    for key, value in c.items():
        for parent in ("mine hits", "collisions", "time-outs", closer):
            if key.startswith(parent + ":"):
                assert 0 <= value <= c[parent], key
        if key.startswith(f"{closer}: outranked"):
            assert value <= beaten, key
        if key.startswith("time-outs: ended farther,"):  # the far time-outs, split by what their last moves saw
            assert value <= c["time-outs: ended farther"], key
    assert c["mine hits"] + c["collisions"] + c["time-outs"] + c["successes"] <= c["trials"] * 2
    # a value channel that stores Q (value_learning=replace) keeps point templates: no interval is wider than 0
    run = tmp_path / "replace"
    run_one(["config=minefield_immediate", "learner.params=lab", "learner.value_learning=replace", "agents=2", "trials=20", "seeds=2",
             "window=10", "progress=false", "logging.figures=false", f"out={run}"], verbose=False)
    c = diag.diagnose(run, 5)
    assert c[f"{closer}: another move's Q above every such move"] > 0
    assert c[f"{closer}: outranked, the best such move's node's value interval wider than 0.25"] == 0
    # with the lookahead aid the diagnosis acts on it as the policy does, and counts the marked mine hits
    run = tmp_path / "lookahead"
    run_one(["config=minefield_immediate", "learner.params=lab", "env.lookahead=true", "agents=2", "trials=20", "seeds=2", "window=10",
             "progress=false", "logging.figures=false", f"out={run}"], verbose=False)
    c = diag.diagnose(run, 5)
    marked = c["mine hits: the lookahead aid had marked the move (injected Q 0)"]
    assert "mine hits: the lookahead aid had marked the move (injected Q 0)" in c and 0 <= marked <= c["mine hits"]
    # with readout_part_fallback it counts the moves read through the fallback, apart from the uncommitted reads
    run = tmp_path / "fallback"
    run_one(["config=minefield_immediate", "learner.params=lab", "learner.part_vigilance=mine_sonar[*]:0.6,target_bearing:1.0",
             "learner.readout_action_vigilance=true", "learner.readout_part_fallback=true", "agents=2", "trials=20",
             "seeds=2", "window=10", "progress=false", "logging.figures=false", f"out={run}"], verbose=False)
    c = diag.diagnose(run, 5)
    assert c["steps where some allowed move's Q is read through the part fallback"] > 0  # new states are common
    hits = "mine hits: the move's Q read through the part fallback (no node of it passed the parts)"
    assert c[hits] + c["mine hits: the move's Q read from the uncommitted node"] <= c["mine hits"]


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


def test_pursuit_end_game_values_split_by_learn_count(monkeypatch):
    """The end-game value table's split by learn count puts each pair in the row of its
    smaller count, the rows add up to every pair, and mismatched counts are refused."""
    import pytest
    import torch

    diag = load_example("pursuit_greedy_diagnosis", monkeypatch)
    stay = torch.tensor([0.5, 0.4, 0.3, 0.9, 0.2, 0.6])
    along = torch.tensor([0.4, 0.4, 0.5, 0.1, 0.2, 0.7])
    n_stay = torch.tensor([0, 3, 30, 500, 7, 120])
    n_along = torch.tensor([9, 50, 40, 200, 25, 100])
    lines = diag.end_game_q_lines(stay, along, n_stay, n_along)
    rows = {line.split(" | ")[0][2:]: line.split(" | ")[1:] for line in lines
            if line.startswith("| ") and line.split(" | ")[0][2:] in ("0", "1-4", "5-19", "20-99", "≥ 100")}
    assert {k: int(v[0]) for k, v in rows.items()} == {"0": 1, "1-4": 1, "5-19": 1, "20-99": 1, "≥ 100": 2}
    assert rows["≥ 100"][1] == "+0.3500"  # (0.8 - 0.1) / 2
    assert rows["20-99"][3].strip(" |") == "0.0%"  # 0.3 < 0.5: stay below
    # torch.median takes the lower of the two middle values
    assert "Median learns of the node read: 7 for Q(stay), 40 for the best Q along." in lines
    assert not any("fewer learns" in line for line in diag.end_game_q_lines(stay, along))
    with pytest.raises(ValueError, match="n_stay"):
        diag.end_game_q_lines(stay, along, n_stay)
    with pytest.raises(ValueError, match="shape"):
        diag.end_game_q_lines(stay, along, n_stay[:2], n_along[:2])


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
    assert "--variant turns" in table and "env.move_order=turns" in table
    with open(results / "figs12_14_turns_summary.csv", newline="") as f:
        assert [r["state"] for r in csv.DictReader(f)] == list(turns.states)
    assert "env.move_order=turns" not in (results / "figs12_14.md").read_text()
    with pytest.raises(ValueError, match="variant='turn' is not one of"):
        figs.overrides(figs.Args(variant="turn"), "cat")
