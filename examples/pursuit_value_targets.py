"""Do a pursuit learner's values match what its moves now earn? Q of the nodes read in the end game against their one-step targets.

Loads the learner of a pursuit run folder (``move_order="turns"``, finished or
checkpointed) and plays ``--trials`` greedy trials per field, without learning. For every
move it takes the node read for the chosen move (the node TD-FALCON reads ``Q(s, a)``
from) and the move's one-step target under the current values,
``r + γ·max_a' Q(s', a')`` (``s'`` the mover's next observation, no bootstrap on a
terminal step), the target the learner would learn from. Per node it averages those
targets, and splits them into the reward and the bootstrap term and by where the move
went (the Chebyshev distance to the prey before and after the move).

Then, for the end game of :mod:`pursuit_greedy_diagnosis` (a predator 2 cells from the prey
whose closer cells are all held, with a free move along at distance 2), it compares, by
the smaller learn count of the two nodes (``learner.td_learning_schedule=visits``),
Q(stay) and the best Q along with the mean targets realised through the same nodes in
this play. A node's Q above its realised targets was learned from other samples than the
ones greedy play now draws through it. A last table splits the moves and the end-game pairs
by the predator's place in the turn order.

With ``--learn`` the learner learns every move as in training (in memory; the run folder is
not changed), and a table says where each new value was written: into the node read for
the move, into another committed node (the resonance search of state, move and new Q may
pick one), or into a new node.

Writes ``--out`` (default ``docs/results/pursuit/value_targets_<run>.md``) and prints it.

Usage::

    python examples/pursuit_value_targets.py runs/pursuit_turns/RUN --trials 10
    python examples/pursuit_value_targets.py runs/pursuit_turns/RUN --trials 10 --learn
    python examples/pursuit_value_targets.py --tiny
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pursuit_greedy_diagnosis import (  # noqa: E402
    LEARN_BINS, end_game_moves, moves_along, read_learns, tiny_run, write_report)

from torchrl_falcon.envs.prey import STAY  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: per-node sums kept over the play: count, target, reward, bootstrap term, moves from distance 2,
#: moves from distance 2 that ended at distance 3 or more
FIELDS = ("n", "target", "reward", "boot", "from2", "from2_out")


class NodeTargets:
    """Per-node sums of the one-step targets realised through each node ``[G, capacity]``.

    >>> t = NodeTargets(num_networks=1, capacity=3)
    >>> t.add(torch.tensor([0, 0]), torch.tensor([1, 1]), target=torch.tensor([0.3, 0.5]),
    ...       reward=torch.tensor([0.3, 0.5]), boot=torch.zeros(2), d0=torch.tensor([2, 2]), d1=torch.tensor([2, 3]))
    >>> t.mean("target", torch.tensor([0]), torch.tensor([1])).tolist()
    [0.4000000059604645]
    >>> t.mean("from2_out", torch.tensor([0]), torch.tensor([1])).tolist()  # of the moves from distance 2
    [0.5]
    >>> t.count(torch.tensor([0]), torch.tensor([2])).tolist()
    [0]
    """

    def __init__(self, num_networks: int, capacity: int):
        if num_networks < 1 or capacity < 1:
            raise ValueError(f"NodeTargets: num_networks={num_networks} and capacity={capacity} must be >= 1")
        self.capacity = capacity
        self.sums = {f: torch.zeros(num_networks * capacity, dtype=torch.float64) for f in FIELDS}

    def _key(self, g: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
        if (j < 0).any() or (j >= self.capacity).any():
            raise ValueError(f"NodeTargets: node index out of 0..{self.capacity - 1}: {j.tolist()}")
        return g.long() * self.capacity + j.long()

    def grow(self, capacity: int) -> None:
        """Room for nodes up to ``capacity - 1`` (a network that learns grows)."""
        if capacity > self.capacity:
            pad = lambda v: torch.nn.functional.pad(v.view(-1, self.capacity), (0, capacity - self.capacity))  # noqa: E731
            self.sums = {f: pad(v).flatten() for f, v in self.sums.items()}
            self.capacity = capacity

    def add(self, g, j, target, reward, boot, d0, d1) -> None:
        """One realised move per entry: network ``g``, node read ``j``, its target, reward and
        bootstrap term, and the mover's distance to the prey before (``d0``) and after (``d1``)."""
        key, from2 = self._key(g, j), (d0 == 2)
        for name, v in (("n", torch.ones_like(target)), ("target", target), ("reward", reward), ("boot", boot),
                        ("from2", from2), ("from2_out", from2 & (d1 >= 3))):
            self.sums[name].index_add_(0, key, v.double())

    def count(self, g, j) -> torch.Tensor:
        return self.sums["n"][self._key(g, j)].long()

    def mean(self, name: str, g, j) -> torch.Tensor:
        """Mean of ``name`` over the moves realised through each node (``from2_out``: of its moves
        from distance 2); NaN where there were none."""
        key = self._key(g, j)
        den = self.sums["from2" if name == "from2_out" else "n"][key]
        return torch.where(den > 0, self.sums[name][key] / den.clamp(min=1), torch.nan)


def one_step_terms(policy, nxt) -> tuple[torch.Tensor, torch.Tensor]:
    """``(r, γ·max_a' Q(s', a'))`` ``[B, K]`` of every agent's transition into ``nxt`` (the
    ``("next", group)`` entries of a step), as the learner forms its Q-learning target:
    ``max`` over the allowed next moves (all when none is), and no bootstrap where the step
    ended the trial (``terminated``; also ``truncated`` unless ``bootstrap_truncated``)."""
    cfg, shape = policy.config, nxt["reward"].shape[:-1]
    q1 = policy.q_values(nxt["observation"].reshape(policy.num_networks, -1)).view(*shape, -1)
    nmask = nxt["action_mask"].bool()
    q1 = q1.masked_fill(~(nmask | ~nmask.any(-1, True)), -1.0).amax(-1)
    stop = nxt["terminated"] if cfg.bootstrap_truncated else nxt["done"]
    return nxt["reward"][..., 0], cfg.td_discount * q1 * (~stop[..., 0].bool()).to(q1.dtype)


def acted_nodes(policy, obs: torch.Tensor, nets: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(Q, J)`` ``[G, A]`` the policy's forward pass just read for ``obs`` ``[G, D]`` from the
    networks ``nets`` (None: all): the values it acted on and the node each was read from.
    The same query as the forward's, so FusionART's winners cache answers it. Networks not
    read hold NaN and node 0."""
    out = policy.q_values(obs if nets is None else obs[nets], networks=nets, winners=True)
    if nets is None:
        return out
    q = obs.new_full((obs.shape[0], out[0].shape[-1]), float("nan")).index_copy(0, nets, out[0])
    return q, torch.zeros_like(q, dtype=torch.long).index_copy(0, nets, out[1])


class LearnWatch:
    """Wraps ``policy.net.learn`` to keep, for each call, the node every network learned into
    (``[G]`` long, -1 where it did not learn)."""

    def __init__(self, net):
        self.net, self.orig, self.won = net, net.learn, None
        net.learn = self

    def __call__(self, inputs, mask=None, networks=None, **kwargs):
        won = self.orig(inputs, mask=mask, networks=networks, **kwargs)  # -1 where masked
        if networks is None:
            self.won = won.clone()
        else:
            self.won = torch.full((self.net.num_networks,), -1, dtype=torch.long, device=won.device)
            self.won[networks] = won
        return won


def play(run: str | Path, trials: int = 10, learn: bool = False) -> dict:
    """Greedy play of the run's learner; the realised targets per node and the end-game pairs.
    With ``learn`` the learner also learns every move, as in training (in memory only), and
    each learning step is kept: the node read for the move, the node it learned into, and
    that node's Q before and after."""
    from tensordict.nn import InteractionType, set_interaction_type
    from torchrl.envs.utils import step_mdp

    from torchrl_falcon.envs._grid import chebyshev
    from torchrl_falcon.envs.pursuit import SUCCESS
    from torchrl_falcon.trainers.trial_loop import Trainer

    trainer = Trainer.from_run(Path(run))
    if trainer.cfg.env != "pursuit":
        raise ValueError(f"{run} is a {trainer.cfg.env!r} run; this script reads pursuit runs")
    env, policy = trainer.env, trainer.learner.policy
    if env.move_order != "turns":
        raise ValueError(f"{run} has env.move_order={env.move_order!r}; this script needs 'turns' (one mover a step)")
    B, K, G = env.batch_size[0], env.num_predators, env.batch_size[0] * env.num_predators
    net, gamma = policy.net, policy.config.td_discount
    sums = NodeTargets(G, net.capacity)
    pairs = {k: [] for k in ("g", "j_stay", "j_along", "q_stay", "q_along", "n_stay", "n_along")}
    moves = {k: [] for k in ("g", "d0", "stay", "q", "reward", "boot")}  # every realised move
    g_index = torch.arange(G).view(B, K)
    captures = 0
    watch = LearnWatch(net) if learn else None
    writes = {k: [] for k in ("g", "read", "won", "q_read", "q_new", "before", "fresh_won")}
    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        for _ in range(trials):
            td = env.reset()
            ended = torch.zeros(B, dtype=torch.bool)
            while not ended.all():
                pos0, prey0 = env._pos.clone(), env._prey.clone()
                movers = td["agents", "mask"].clone() & ~ended[:, None]
                obs = td["agents", "observation"].reshape(G, -1)
                nets = policy._active_subset(td["agents", "mask"].reshape(G).bool())  # the networks it reads
                td = policy(td)
                q, J = acted_nodes(policy, obs, nets)  # [G, A]: the values acted on, the nodes read
                q, J = q.view(B, K, -1), J.view(B, K, -1)
                allowed, action = td["agents", "action_mask"], td["agents", "action"].long()
                td = env.step(td)
                reward, boot = one_step_terms(policy, td["next", "agents"])
                d0, d1 = chebyshev(pos0, prey0[:, None]), chebyshev(env._pos, prey0[:, None])
                j_taken = J.gather(-1, action[..., None])[..., 0]
                for name, v in (("g", g_index), ("d0", d0), ("stay", action == STAY), ("q", q.gather(-1, action[..., None])[..., 0]),
                                ("reward", reward), ("boot", boot)):
                    moves[name].append(v[movers])
                sums.grow(net.capacity)
                sums.add(g_index[movers], j_taken[movers], (reward + boot)[movers], reward[movers], boot[movers],
                         d0[movers], d1[movers])
                blocked = end_game_moves(env, pos0, prey0, env._pos, movers)["blocked"]
                along = moves_along(env, pos0, prey0, allowed)
                sel = blocked & along.any(-1)
                best, at = q.masked_fill(~along, -1.0).max(-1)
                j_along = J.gather(-1, at[..., None])[..., 0]
                for name, v in (("g", g_index), ("j_stay", J[..., STAY]), ("j_along", j_along),
                                ("q_stay", q[..., STAY]), ("q_along", best)):
                    pairs[name].append(v[sel])
                n = read_learns(policy, J.view(G, -1))  # read before the step: the counts the values were acted on with
                if n is not None:
                    n = n.view(B, K, -1)
                    pairs["n_stay"].append(n[..., STAY][sel])
                    pairs["n_along"].append(n.gather(-1, at[..., None])[..., 0][sel])
                if learn:  # learn the step as training does; keep where each move's value was written
                    before, committed = net.node_values().clone(), net.num_committed.clone()
                    policy.update(td)
                    won = watch.won.view(B, K)
                    ok = movers & (won >= 0)
                    after = net.node_values()
                    wg, ww = g_index[ok], won[ok]
                    for name, v in (("g", wg), ("read", j_taken[ok]), ("won", ww), ("q_read", q.gather(
                            -1, action[..., None])[..., 0][ok]), ("q_new", after[wg, ww]),
                            ("before", torch.where(ww < committed[wg], before[wg, ww.clamp(max=before.shape[1] - 1)],
                                                   torch.nan)), ("fresh_won", ww >= committed[wg])):
                        writes[name].append(v)
                now = td["next", "done"][:, 0] & ~ended
                captures += int((now & (td["next", "outcome"][:, 0] == SUCCESS)).sum())
                ended |= now
                td = step_mdp(td)
    pairs = {k: torch.cat(v) for k, v in pairs.items() if v}
    moves = {k: torch.cat(v) for k, v in moves.items()}
    writes = {k: torch.cat(v) for k, v in writes.items()} if learn else None
    return dict(run=Path(run), trials=trials, B=B, K=K, gamma=gamma, sums=sums, pairs=pairs, moves=moves,
                writes=writes, captures=captures)


def writes_lines(writes: dict, pairs: dict, fewer: torch.Tensor | None) -> list[str]:
    """Where each learned move's new value went: into the node read for the move, another
    committed node, or a new one; and, for the nodes read in the end game's well-learned pairs
    (both ≥ 100 learns), what was written into them."""
    n = writes["g"].numel()
    if n == 0:
        return ["No move was learned."]
    same = writes["won"] == writes["read"]
    fresh, other = writes["fresh_won"], ~same & ~writes["fresh_won"]
    moved = writes["q_new"] - writes["before"]
    lines = ["Where each learned move's new value was written (with learning on, in memory only; the node "
             "learned into is the resonance winner of state, move and new Q):", "",
             "| written into | moves | share | written Q − that node's Q before: mean | mean absolute |",
             "|---|---:|---:|---:|---:|"]
    for name, sel in (("the node read for the move", same), ("another committed node", other), ("a new node", fresh)):
        m = moved[sel & ~moved.isnan()]
        lines.append(f"| {name} | {int(sel.sum())} | {sel.double().mean():.1%} | "
                     + (f"{m.mean():+.4f} | {m.abs().mean():.4f} |" if m.numel() else "– | – |"))
    if fewer is None or not (fewer >= 100).any():
        return lines
    lines += ["", "Writes into the nodes read in the end game's pairs with both counts ≥ 100 (the last table's "
              "bottom row), by node role and by which node the move had read:", "",
              "| nodes | nodes | writes | from a move that read the same node | its written Q − Q before: mean | "
              "from a move that read another node | its written Q − Q before: mean |",
              "|---|---:|---:|---:|---:|---:|---:|"]
    cap = int(max(writes["won"].max(), writes["read"].max(), pairs["j_stay"].max(), pairs["j_along"].max())) + 1
    key = writes["g"] * cap + writes["won"]
    for role in ("stay", "along"):
        nodes = torch.unique(pairs["g"][fewer >= 100] * cap + pairs[f"j_{role}"][fewer >= 100])
        into = torch.isin(key, nodes)
        cells = []
        for sel in (into & same, into & ~same):
            m = moved[sel & ~moved.isnan()]
            cells += [f"{int(sel.sum())}", f"{m.mean():+.4f}" if m.numel() else "–"]
        lines.append(f"| {role} | {nodes.numel()} | {int(into.sum())} | " + " | ".join(cells) + " |")
    return lines


def turn_lines(moves: dict, pairs: dict, fewer: torch.Tensor | None, K: int) -> list[str]:
    """By the predator's place in the turn order: how often its moves were paid 0 (under turns
    the time-out's 0 goes to the last predator's move), and its share of the end-game pairs."""
    lines = ["By the predator's place in the turn order (under turns a step pays its mover only, so a time-out's "
             "reward lands on the last predator's move):", "",
             "| predator | moves | paid 0 (time-out, collision) | stays at distance 2 | of those paid 0 | "
             "end-game pairs | of them with both counts ≥ 100 | Q: stay − along there |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    k_move = moves["g"] % K
    k_pair = pairs["g"] % K if pairs else None
    for k in range(K):
        m = k_move == k
        zero = m & (moves["reward"] == 0)
        st = m & moves["stay"] & (moves["d0"] == 2)
        cells = [f"{k}", f"{int(m.sum())}", f"{zero.double().sum() / max(int(m.sum()), 1):.1%}", f"{int(st.sum())}",
                 f"{(st & (moves['reward'] == 0)).double().sum() / max(int(st.sum()), 1):.1%}"]
        if k_pair is None:
            cells += ["0", "0", "–"]
        else:
            sel = k_pair == k
            well = sel & (fewer >= 100) if fewer is not None else sel & False
            diff = (pairs["q_stay"] - pairs["q_along"])[sel]
            cells += [f"{int(sel.sum())}", f"{int(well.sum())}", f"{diff.mean():+.4f}" if diff.numel() else "–"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def moves_lines(moves: dict) -> list[str]:
    """Every realised move, by the mover's distance to the prey and whether it stayed: the Q
    it was chosen on against its one-step target."""
    lines = ["Every move of the play, with its one-step target `r + γ·max Q(s′)` under the current values, by the "
             "mover's distance to the prey before it (the prey where it was) and "
             "whether it took the stay action: the Q it was chosen on against the target it realised.", "",
             "| distance | action | moves | Q read | target | reward | γ·max Q′ | Q − target |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for lo, hi, name in ((1, 1, "1"), (2, 2, "2"), (3, 3, "3"), (4, None, "≥ 4")):
        for stay, act in ((True, "stay"), (False, "move")):
            sel = (moves["d0"] >= lo) & ((moves["d0"] <= hi) if hi is not None else True) & (moves["stay"] == stay)
            if not sel.any():
                continue
            q, r, b = moves["q"][sel], moves["reward"][sel], moves["boot"][sel]
            lines.append(f"| {name} | {act} | {int(sel.sum())} | {q.mean():.4f} | {(r + b).mean():.4f} | "
                         f"{r.mean():.4f} | {b.mean():.4f} | {(q - r - b).mean():+.4f} |")
    return lines


def _f(x: torch.Tensor, fmt: str = ".4f") -> str:
    x = x[~x.isnan()]
    return format(x.mean().item(), fmt) if x.numel() else "–"


def report(d: dict, command: str) -> str:
    p, s = d["pairs"], d["sums"]
    mode = "learning as in training" if d.get("writes") is not None else "no learning"
    lines = [f"# Values against realised targets: `{d['run'].name}` ({d['trials']} greedy trials per field, {mode}, "
             f"{d['B']} fields, {d['K']} predators)", "", f"Command: `{command}`", "",
             f"Captures: {d.get('captures', 0)} of {d['trials'] * d['B']} trials. γ = {d['gamma']}.", ""]
    lines += moves_lines(d["moves"]) + [""]
    if not p or p["g"].numel() == 0:
        lines.append("No blocked move had a free move along.")
        if d.get("writes") is not None:
            lines += [""] + writes_lines(d["writes"], p, None)
        lines += [""] + turn_lines(d["moves"], p, None, d["K"])
        return "\n".join(lines) + "\n"
    if "n_stay" not in p:
        lines.append("The run does not count node learns (not the visits schedule): one row for all pairs.")
        fewer = torch.full_like(p["g"], 100)
        bins = ((100, None),)
    else:
        fewer, bins = torch.minimum(p["n_stay"], p["n_along"]), LEARN_BINS
    stats = {}
    for side in ("stay", "along"):
        g, j = p["g"], p[f"j_{side}"]
        stats[side] = dict(n=s.count(g, j), **{f: s.mean(f, g, j) for f in ("target", "reward", "boot", "from2_out")})
    lines += ["The end game's blocked moves with a free move along (as in the greedy diagnosis), by the smaller "
              "learn count of the two nodes read. *target*: the mean one-step target `r + γ·max Q(s′)` realised "
              "through the same node in this play, under the current values.", ""]
    lines += ["| fewer learns | pairs | Q(stay) | stay target | stay: reward / γ·max Q′ | Q along | along target | "
              "along: reward / γ·max Q′ | along: from distance 2 ended at ≥ 3 | Q: stay − along | "
              "target: stay − along |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for lo, hi in bins:
        sel = (fewer >= lo) & ((fewer <= hi) if hi is not None else True)
        if not sel.any():
            continue
        st, al = ({k: v[sel] for k, v in stats[side].items()} for side in ("stay", "along"))
        name = f"{lo}" if lo == hi else (f"{lo}-{hi}" if hi is not None else f"≥ {lo}")
        both = (st["n"] > 0) & (al["n"] > 0)
        dq = p["q_stay"][sel] - p["q_along"][sel]
        dt = (st["target"] - al["target"])[both]
        lines.append(
            f"| {name} | {int(sel.sum())} | {_f(p['q_stay'][sel])} | {_f(st['target'])} ({int((st['n'] > 0).sum())}) "
            f"| {_f(st['reward'])} / {_f(st['boot'])} | {_f(p['q_along'][sel])} | {_f(al['target'])} "
            f"({int((al['n'] > 0).sum())}) "
            f"| {_f(al['reward'])} / {_f(al['boot'])} | {_f(al['from2_out'], '.1%')} | {dq.mean().item():+.4f} "
            f"| {(format(dt.mean().item(), '+.4f') + f' ({int(both.sum())})') if dt.numel() else '–'} |")
    lines += ["", "Q columns: means over the pairs. Target columns: the mean over the pairs of each node's mean "
              "target, over the pairs whose node was taken in this play (their number in brackets); the last "
              "column only over the pairs whose two nodes were both taken."]
    if d.get("writes") is not None:
        lines += [""] + writes_lines(d["writes"], p, fewer)
    lines += [""] + turn_lines(d["moves"], p, fewer, d["K"])
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", nargs="?", help="a pursuit run folder (move_order=turns) with a checkpoint")
    parser.add_argument("--trials", type=int, default=10, help="greedy trials per field")
    parser.add_argument("--out", help="output file (default docs/results/pursuit/value_targets_<run name>.md)")
    parser.add_argument("--tiny", action="store_true", help="train a tiny run in a temp dir, then read it")
    parser.add_argument("--learn", action="store_true",
                        help="learn every move as training does (in memory only; the run folder is not changed), "
                             "and report where each new value was written")
    a = parser.parse_args()
    if a.trials < 1:
        parser.error(f"--trials={a.trials} must be >= 1")
    if a.tiny:
        run = tiny_run(["config=pursuit_non_cooperative", "env.num_predators=3", "env.size=8", "env.move_order=turns",
                        "env.capture_neighbours=3", "learner.td_learning_schedule=visits"], "pursuit_targets_")
        a.run, a.out, a.trials, a.learn = str(run), str(run.parent / "targets.md"), 2, True
    if a.run is None:
        parser.error("give a run folder, or --tiny")
    suffix = "_learn" if a.learn else ""
    out = Path(a.out) if a.out else \
        ROOT / "docs" / "results" / "pursuit" / f"value_targets_{Path(a.run).name}{suffix}.md"
    command = f"python examples/pursuit_value_targets.py {a.run} --trials {a.trials}" + (" --learn" if a.learn else "")
    write_report(report(play(a.run, a.trials, a.learn), command), out)


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
