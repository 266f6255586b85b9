"""Every example runs top to bottom at a tiny size, in a subprocess."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
import torch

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


def test_ring_reward_pays_the_walk_to_the_gap_only_with_the_exact_cat(monkeypatch):
    """``pursuit_ring_reward.py``: in the 96 end games the rounded CAT leaves the walk toward
    the free ring cell paid exactly as staying, and the exact CAT pays it more in 56, never less."""
    ring = load_example("pursuit_ring_reward", monkeypatch)
    games = ring.end_games()
    assert len(games) == 96
    assert all(len(set(held)) == 7 and gap not in held and p not in held for held, p, gap in games)
    short = ring.shortening(games)
    rounded, mean = ring.score("rounded", games, short), ring.score("mean", games, short)
    assert rounded["gain"].abs().max() < 1e-9
    assert int((mean["gain"] > 1e-9).sum()) == 56 and bool((mean["gain"] > -1e-9).all())
    assert torch.allclose(rounded["stay"], torch.full((96,), 1 / 3))  # d^i 2, rounded CAT on the prey


def test_ring_end_game_observations_and_values(monkeypatch):
    """``pursuit_ring_reward.py``: the non-cooperative predator's observation in the end game
    depends on its own cell only (16 kinds), the all-bearing one tells every gap apart; the
    bounded-Q fixed point pays the walk at path 2 exactly ``γ (2/3 - γ)`` more than staying
    under the individual reward, and saturates at 1 once ``r / (1 - γ) > 1``."""
    ring = load_example("pursuit_ring_reward", monkeypatch)
    games = ring.end_games()
    short = ring.shortening(games)
    assert short.any(1).all() and not short[:, ring.STAY].any()
    for state, cat_position, kinds, best in (("non_cooperative", "rounded", 16, 52), ("all_bearing", "rounded", 96, 96)):
        g = ring.groups(ring.observations(games, state, cat_position))
        assert int(g.max()) + 1 == kinds, state
        assert sum(int(short[g == k].sum(0).max()) for k in range(kinds)) == best, state
    lengths = torch.tensor([ring.path_length(p, gap, set(held) | {ring.PREY}, ring.SIZE) for held, p, gap in games])
    for gamma in (0.01, 0.3):
        Q = ring.end_game_values(games, gamma, "individual", "rounded")
        gain = Q.masked_fill(~short, float("-inf")).max(1).values - Q[:, ring.STAY]
        exact = torch.full((24,), gamma * (2 / 3 - gamma), dtype=torch.float64)
        assert torch.allclose(gain[lengths == 2], exact, atol=1e-12), gamma
        assert bool((gain[lengths > 2] > 0).all()) and bool((gain[lengths == 3] < gain[lengths == 2].min()).all())
    Q = ring.end_game_values(games, 0.7, "individual", "rounded")  # 1/3 / (1 - 0.7) > 1: every value saturates
    assert torch.equal(Q[:, ring.STAY], torch.ones(96, dtype=torch.float64))
    with pytest.raises(ValueError, match="reward='shared'"):
        ring.end_game_values(games, 0.3, "shared", "rounded")
    with pytest.raises(ValueError, match="gamma=1.0"):
        ring.end_game_values(games, 1.0, "individual", "rounded")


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


@pytest.mark.parametrize("bootstrap_truncated", [False, True])
def test_pursuit_value_targets_match_the_learners_target(bootstrap_truncated, monkeypatch):
    """``r + γ·max Q(s')`` of the value-target script equals the learner's own TD target
    (``TD_err + Q(s, a)``) on the same transitions, time-outs included."""
    from torchrl.envs.utils import step_mdp

    from torchrl_falcon.envs import PursuitEnv
    from torchrl_falcon.modules import TDFalconPolicy

    vt = load_example("pursuit_value_targets", monkeypatch)
    env = PursuitEnv(num_predators=3, size=6, state="non_cooperative", prey_policy="stationary",
                     move_order="turns", capture_neighbours=2, max_steps=2, batch_size=[16], seed=1)
    policy = TDFalconPolicy.for_env(env, "pursuit", seed=0, complement_dims=(), td_discount=0.5,
                                    bootstrap_truncated=bootstrap_truncated)
    td, compared, stops = env.reset(), 0, 0
    for _ in range(12):  # learn a few steps, so that Q(s', ·) is not all the initial value
        td = policy(td)
        td = env.step(td)
        nxt = td["next", "agents"]
        reward, boot = vt.one_step_terms(policy, nxt)
        G = policy.num_networks
        stop = (nxt["terminated"] if bootstrap_truncated else nxt["done"]).reshape(G)
        q_new, td_err, q_sa = policy._td_target(
            td["agents", "observation"].reshape(G, -1), nxt["observation"].reshape(G, -1),
            td["agents", "action"].reshape(G).long(), nxt["reward"].reshape(G), stop,
            nxt["action_mask"].reshape(G, -1).bool(), None, td, None)
        mover = td["agents", "mask"].reshape(G)
        torch.testing.assert_close((reward + boot).reshape(G)[mover], (td_err + q_sa)[mover])
        compared += int(mover.sum())
        stops += int((stop & mover).sum())
        policy.update(td)
        td = step_mdp(td)
        td = env.reset(td.exclude("next")) if bool(td["done"].any()) else td
    assert compared > 100 and stops > 0
    assert float(boot.abs().max()) > 0  # the bootstrap term was exercised


def test_pursuit_value_targets_reads_what_the_forward_read(monkeypatch):
    """``acted_nodes`` gives the values the forward pass acted on and their nodes, answered by
    FusionART's winners cache (no second search), with and without reading only the movers'
    networks; ``read_learns`` gives those nodes' learn counts, 0 for the uncommitted node."""
    from torchrl.envs.utils import step_mdp

    from torchrl_falcon.envs import PursuitEnv
    from torchrl_falcon.modules import TDFalconPolicy

    vt = load_example("pursuit_value_targets", monkeypatch)
    diag = load_example("pursuit_greedy_diagnosis", monkeypatch)
    env = PursuitEnv(num_predators=3, size=6, state="non_cooperative", prey_policy="stationary",
                     move_order="turns", capture_neighbours=2, max_steps=4, batch_size=[8], seed=1)
    policy = TDFalconPolicy.for_env(env, "pursuit", seed=0, complement_dims=(), td_learning_schedule="visits")
    G, net = policy.num_networks, policy.net
    fresh_calls = []
    import torchrl_falcon.modules.fusion_art_readout as readout

    orig = readout.winners
    monkeypatch.setattr(readout, "winners", lambda *a: fresh_calls.append(1) or orig(*a))
    td, subsets = env.reset(), 0
    for step in range(16):
        policy.subset_min_skipped = 0 if step % 2 else 2048  # odd steps read the movers' networks only
        obs = td["agents", "observation"].reshape(G, -1)
        mover = td["agents", "mask"].reshape(G).bool()
        nets = policy._active_subset(mover)
        subsets += nets is not None
        td = policy(td)
        calls = len(fresh_calls)
        q, J = vt.acted_nodes(policy, obs, nets)
        assert len(fresh_calls) == calls  # the cache answered
        torch.testing.assert_close(q[mover], td["agents", "action_value"].reshape(G, -1)[mover])
        full = net.action_winners([policy.encoder(obs), None, None])
        assert torch.equal(J[mover], full[mover])
        n = diag.read_learns(policy, J)
        learns = policy._node_learns()
        committed = J < net.num_committed[:, None]
        assert torch.equal(n[committed], learns.gather(1, J)[committed]) and not n[~committed].any()
        assert torch.equal(diag.read_learns(policy, J, ~committed), n)  # the caller's mask, the same counts
        td = env.step(td)
        policy.update(td)
        td = step_mdp(td)
        td = env.reset(td.exclude("next")) if bool(td["done"].any()) else td
    assert subsets > 0 and int(policy._node_learns().max()) > 1
    no_visits = TDFalconPolicy.for_env(env, "pursuit", seed=0, complement_dims=())
    assert diag.read_learns(no_visits, J) is None


def test_pursuit_value_targets_node_sums_and_report(monkeypatch):
    """Node sums average per node, refuse out-of-range nodes, and the report puts each pair
    in the row of its smaller learn count with the stay-minus-along differences."""
    vt = load_example("pursuit_value_targets", monkeypatch)
    sums = vt.NodeTargets(num_networks=2, capacity=4)
    g, j = torch.tensor([0, 0, 1, 1, 1]), torch.tensor([0, 1, 0, 1, 1])
    target = torch.tensor([0.34, 0.30, 0.50, 0.20, 0.30])
    sums.add(g, j, target, target - 0.01, torch.full((5,), 0.01), torch.tensor([2, 2, 2, 2, 1]),
             torch.tensor([2, 3, 2, 2, 1]))
    assert sums.count(torch.tensor([1]), torch.tensor([1])).tolist() == [2]
    torch.testing.assert_close(sums.mean("target", torch.tensor([1]), torch.tensor([1])),
                               torch.tensor([0.25], dtype=torch.float64))
    assert sums.mean("from2_out", torch.tensor([0, 1]), torch.tensor([1, 1])).tolist() == [1.0, 0.0]
    assert sums.mean("target", torch.tensor([0]), torch.tensor([3])).isnan().all()  # never taken
    with pytest.raises(ValueError, match="node index"):
        sums.count(torch.tensor([0]), torch.tensor([4]))
    pairs = dict(g=torch.tensor([0, 1]), j_stay=torch.tensor([0, 0]), j_along=torch.tensor([1, 1]),
                 q_stay=torch.tensor([0.36, 0.40]), q_along=torch.tensor([0.33, 0.30]),
                 n_stay=torch.tensor([150, 3]), n_along=torch.tensor([120, 60]))
    moves = dict(g=torch.tensor([0, 1, 1]), d0=torch.tensor([2, 2, 1]), stay=torch.tensor([True, False, True]), q=torch.tensor([0.3, 0.2, 0.5]),
                 reward=torch.tensor([0.33, 0.25, 0.5]), boot=torch.tensor([0.01, 0.0, 0.0]))
    text = vt.report(dict(run=Path("r"), trials=1, B=1, K=2, gamma=0.01, sums=sums, pairs=pairs, moves=moves), "cmd")
    assert "| 2 | stay | 1 | 0.3000 | 0.3400 | 0.3300 | 0.0100 | -0.0400 |" in text
    # networks 0 and 1 are predators 0 and 1 of one field
    assert "| 0 | 1 | 0.0% | 1 | 0.0% | 1 | 1 | +0.0300 |" in text
    assert "| 1 | 2 | 0.0% | 0 | 0.0% | 1 | 0 | +0.1000 |" in text
    rows = {line.split(" | ")[0][2:]: line.split(" | ")[1:] for line in text.splitlines() if line.startswith("| ")}
    assert rows["≥ 100"][0] == "1" and rows["1-4"][0] == "1" and "20-99" not in rows
    assert rows["≥ 100"][1] == "0.3600" and rows["≥ 100"][2] == "0.3400 (1)"  # Q(stay), its node's mean target
    assert rows["≥ 100"][5] == "0.3000 (1)" and rows["≥ 100"][7] == "100.0%"  # along target; its one move left d 2
    assert rows["≥ 100"][8] == "+0.0300" and rows["≥ 100"][9].startswith("+0.0400 (1)")


def test_pursuit_value_targets_learn_watch_keeps_the_learned_nodes(monkeypatch):
    """The watch on ``FusionART.learn`` gives every network's learned node, -1 where it did not
    learn (masked out, or outside ``networks``), and returns what learn returns."""
    from torchrl_falcon.modules.fusion_art import FusionART

    vt = load_example("pursuit_value_targets", monkeypatch)
    net = FusionART((2, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5, num_networks=3)
    watch = vt.LearnWatch(net)
    x = [torch.tensor([[1.0, 0.0]] * 3), torch.tensor([[0.0, 1.0]] * 3), torch.tensor([[0.3, 0.7]] * 3)]
    won = net.learn(x, mask=torch.tensor([True, False, True]))
    assert watch.won.tolist() == [0, -1, 0] and won.tolist() == [0, -1, 0]
    torch.testing.assert_close(net.node_values()[0, 0], torch.tensor(0.3))
    won = net.learn([v[:1] for v in x], networks=torch.tensor([1]))
    assert won.tolist() == [0] and watch.won.tolist() == [-1, 0, -1]


def test_compare_runs_pairs_seeds_and_refuses_bad_windows(monkeypatch):
    """The paired difference is taken seed by seed; windows that are not whole, or not yet
    recorded in both runs, are refused with the value named."""
    cr = load_example("compare_runs", monkeypatch)
    a = torch.tensor([[0.0, 1.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    b = torch.tensor([[1.0, 1.0, 0.0, 1.0], [1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, float("nan")]])
    rows = cr.paired(a, b, 2, [2])
    assert rows[0]["diff"] == pytest.approx(0.5 / 3) and (rows[0]["above"], rows[0]["level"], rows[0]["below"]) == (1, 2, 0)
    assert rows[0]["a"] == pytest.approx(1.5 / 3) and rows[0]["diff_std"] > 0
    with pytest.raises(ValueError, match="window end 3"):
        cr.paired(a, b, 2, [3])
    with pytest.raises(ValueError, match="window end 6 is past"):
        cr.paired(a, b, 2, [6])
    # seed 2 of b recorded trial 3 but not trial 4: a mean over its window still exists (nanmean), so
    # an entirely missing window is what is refused
    c = b.clone()
    c[2, 2:] = float("nan")
    with pytest.raises(ValueError, match="not complete"):
        cr.paired(a, c, 2, [4])
    text = cr.report("ra", "rb", "success", rows, dict(seed=0, seeds=3), "cmd")
    assert "| 2 | 50.0% ± 40.8% | 66.7% ± 47.1% | +16.7 ± 23.6 pts | 1 / 2 / 0 |" in text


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
