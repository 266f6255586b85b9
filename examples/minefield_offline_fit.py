"""Why BP learns almost nothing on the minefield while RPROP learns: the optimizers on a fixed data set.

Under immediate reward the baselines learn ``Q(s, a) = r`` (γ = 0): the step's utility
``1 / (1 + distance to target)``, 0 for a mine, 1 at the target. So the five actions of one
state differ by little (about 0.01 between two moves, about 0.1 between a move and a mine),
while ``r`` varies much more from state to state. The hypothesis: SGD on the paper's
(state, one-hot action) → Q network fits the state part of ``r`` and never ranks the
actions, while full-batch Rprop (sign-based steps) does.

This script takes the learning out of the loop:

1. it collects a fixed data set of (observation, action, reward) from a uniformly random
   policy over the allowed actions (``MinefieldEnv.rand_action``), one vehicle on the 16x16
   field with 10 mines, immediate reward, ``--fields`` fields at once; the last 10% of the
   fields are held out, and for their states the env state is kept too;
2. it fits ``Q(s, a) → r`` from the same initial weights and data order with: online SGD
   (lr 0.25, momentum 0.5, one sample at a time: the paper's BP), SGD on minibatches of 32,
   full-batch ``torch.optim.Rprop`` (lr 0.25), Rprop on minibatches of 32, full-batch SGD as
   many steps as full-batch Rprop (the same gradients, a different step rule), and online SGD
   on the DQN head (state → 5 Q, linear output, loss on the taken action);
3. it measures, per fitted network, the held-out MSE and how it ranks the actions: every
   held-out state is re-created in a probe ``MinefieldEnv`` (``reset_from_layout``, five
   copies) and stepped with each of the five actions, which gives the true ``r`` of every
   allowed action; the probe MSE is split into a *state* part (error of the mean over the
   state's allowed actions) and an *action* part (error of the deviations from that mean: what
   an action-blind predictor cannot get below), plus pairwise ranking accuracy and top-1;
4. it plays ``--eval-trials`` fresh trials greedily (allowed actions only, ties at random) with
   each network, all on the same layouts, next to the random policy and the one-step oracle
   (greedy on the true ``r`` from the probe env), and reports success, mine and time-out rates.

Outputs: ``<out>/offline_fit.md`` and ``<out>/offline_fit.csv`` (default out:
``docs/results/minefield``).

Usage::

    python examples/minefield_offline_fit.py            # ~60,000 transitions, a few minutes on one core
    python examples/minefield_offline_fit.py --tiny     # a smoke run in a temp dir
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import platform
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torchrl.envs.utils import step_mdp

from torchrl_falcon.envs.minefield import ACTIVE, NUM_ACTIONS, OUTCOMES, MinefieldEnv
from torchrl_falcon.modules.q_network import QNetwork

ROOT = Path(__file__).resolve().parents[1]
A = NUM_ACTIONS


@dataclass
class Args:
    fields: int = 500            # B fields collected at once
    steps: int = 120             # env steps per field: B * steps transitions
    epochs: int = 5              # passes of the online / minibatch methods
    full_batch_steps: int = 500  # steps of the full-batch methods
    batch: int = 32
    hidden: int = 36             # the paper's BP net (all methods use it, from the same weights)
    lr: float = 0.25
    momentum: float = 0.5
    probe_states: int = 3000     # held-out states whose every action is probed
    eval_trials: int = 1000
    seed: int = 0
    out: str = str(ROOT / "docs" / "results" / "minefield")
    command: str = "python examples/minefield_offline_fit.py"


def make_env(batch: int, seed: int) -> MinefieldEnv:
    return MinefieldEnv(num_agents=1, size=16, num_mines=10, reward_scheme="immediate", batch_size=[batch], seed=seed)


# ---------------------------------------------------------------------------- data
def collect(args: Args) -> dict:
    """Random-policy transitions; the last 10% of the fields are held out, with their env states."""
    B = args.fields
    held = torch.arange(B) >= B - max(1, B // 10)
    env = make_env(B, args.seed)
    td = env.reset()
    keep = {k: [] for k in ("obs", "act", "mask", "rew", "active", "mines", "target", "pos", "heading")}
    for _ in range(args.steps):
        st = env.get_extra_state()["state"]
        for k, name in (("mines", "_mines"), ("target", "_target"), ("pos", "_pos"), ("heading", "_heading")):
            keep[k].append(st[name][held])
        td = env.rand_action(td)
        keep["obs"].append(td["agents", "observation"][:, 0].clone())
        keep["act"].append(td["agents", "action"][:, 0].clone())
        keep["mask"].append(td["agents", "action_mask"][:, 0].clone())
        keep["active"].append(td["agents", "mask"][:, 0].clone())
        nxt, td = env.step_and_maybe_reset(td)
        keep["rew"].append(nxt["next", "agents", "reward"][:, 0, 0].clone())
    data = {k: torch.stack(v, 1) for k, v in keep.items()}  # [B or B_held, T, ...]
    assert bool(data["active"].all()), "with one vehicle and auto-reset every recorded step is an active one"
    train = {k: data[k][~held].flatten(0, 1) for k in ("obs", "act", "rew")}
    test = {k: data[k][held].flatten(0, 1) for k in ("obs", "act", "mask", "rew")}
    for k in ("mines", "target", "pos", "heading"):
        test[k] = data[k].flatten(0, 1)
    return {"train": train, "test": test}


_PROBE: dict = {}


def true_rewards(states: dict, chunk: int = 500) -> torch.Tensor:
    """``[n, 5]``: the immediate reward of each action in ``states``, from a probe env.

    ``states`` holds ``mines`` ``[n, S, S]``, ``target``, ``pos``, ``heading`` (the env's own state
    tensors) and the recorded ``obs``; with ``act`` and ``rew`` the taken action's probed reward is
    checked against the recorded one. Each state is placed in five fields of a probe
    ``MinefieldEnv`` (``reset_from_layout``) and each copy steps one action; the probe's
    observation must equal the recorded one.
    """
    if chunk not in _PROBE:
        _PROBE[chunk] = make_env(A * chunk, seed=12345)
    env = _PROBE[chunk]
    out, n_all = [], states["obs"].shape[0]
    for start in range(0, n_all, chunk):
        part = torch.arange(start, min(start + chunk, n_all))
        n = part.numel()
        pad = torch.cat((part, part[-1:].expand(chunk - n)))
        mines, target, pos, heading = (states[k][pad].repeat_interleave(A, 0)
                                       for k in ("mines", "target", "pos", "heading"))
        td = env.reset_from_layout(mines=mines, target=target, positions=pos, headings=heading)
        obs = td["agents", "observation"].view(chunk, A, -1)[:n, 0]
        assert torch.allclose(obs, states["obs"][part]), "the probe env does not re-create the recorded state"
        td["agents", "action"] = torch.arange(A).repeat(chunk)[:, None]
        out.append(env.step(td)["next", "agents", "reward"].view(chunk, A)[:n])
    r = torch.cat(out)
    if states.get("rew") is not None:
        taken = r.gather(1, states["act"][:, None])[:, 0]
        assert torch.allclose(taken, states["rew"]), "probe reward of the taken action differs from the data"
    return r


# ---------------------------------------------------------------------------- networks
def make_net(args: Args, architecture: str) -> QNetwork:
    """The project's Q-network (one field, one vehicle); the same seed gives the same initial weights."""
    output = "sigmoid" if architecture == "state_action" else "linear"
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(args.seed)
        return QNetwork(18, A, 1, 1, architecture=architecture, hidden=args.hidden, output=output)


def q_all(net: QNetwork, obs: torch.Tensor) -> torch.Tensor:
    """``Q(s, ·)`` ``[N, 5]`` through ``QNetwork.forward``."""
    with torch.no_grad():
        return net(obs.view(-1, 1, 1, obs.shape[-1])).view(-1, A)


def q_taken(net: QNetwork, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """``Q(s, a)`` ``[N]`` of the taken actions, differentiable: the MLP of network 0 written out.

    ``MultiAgentMLP`` runs its networks through ``torch.vmap``; for the one network here this is
    the same computation on its stacked ``[1, ...]`` parameters (checked against ``forward``),
    without computing the four other actions or paying vmap's overhead.
    """
    W1, b1, W2, b2 = (p[0] for p in net.parameters())
    pairs = net.architecture == "state_action"
    x = torch.cat((obs, torch.nn.functional.one_hot(act, A).to(obs.dtype)), -1) if pairs else obs
    o = torch.sigmoid(x @ W1.T + b1) @ W2.T + b2
    if pairs:
        return torch.sigmoid(o[:, 0])
    return o.gather(1, act[:, None])[:, 0]


def manual_grads(params, x: torch.Tensor, a: int, r: float, pairs: bool):
    """Gradients of ``½ (Q(s, a) - r)²`` for one sample, without autograd (the online loops)."""
    W1, b1, W2, b2 = (p.data[0] for p in params)
    h = torch.sigmoid(torch.addmv(b1, W1, x))
    j = 0 if pairs else a
    z = torch.dot(W2[j], h) + b2[j]
    if pairs:  # sigmoid output
        q = torch.sigmoid(z)
        dz = (q - r) * q * (1 - q)
    else:      # linear output
        dz = z - r
    gh = W2[j] * dz * h * (1 - h)
    gW2, gb2 = torch.zeros_like(W2), torch.zeros_like(b2)
    gW2[j], gb2[j] = dz * h, dz
    return torch.outer(gh, x)[None], gh[None], gW2[None], gb2[None]


def check_manual_grads(net: QNetwork, train: dict) -> None:
    params = list(net.parameters())
    pairs = net.architecture == "state_action"
    for i in range(3):
        obs, act, r = train["obs"][i:i + 1], train["act"][i:i + 1], train["rew"][i:i + 1]
        auto = torch.autograd.grad(0.5 * ((q_taken(net, obs, act) - r) ** 2).sum(), params)
        x = torch.cat((obs[0], torch.nn.functional.one_hot(act[0], A).float())) if pairs else obs[0]
        for g, m in zip(auto, manual_grads(params, x, int(act[0]), float(r[0]), pairs)):
            assert torch.allclose(g, m, atol=1e-6), "manual gradient differs from autograd"


# ---------------------------------------------------------------------------- fits
def fit_online_sgd(net: QNetwork, train: dict, args: Args, gen: torch.Generator, after_pass=None) -> int:
    """The paper's BP: ``torch.optim.SGD`` one sample at a time, a fresh random order each epoch.

    ``after_pass(pass_number)`` is called after every pass (for the learning curve).
    """
    params = list(net.parameters())
    pairs = net.architecture == "state_action"
    check_manual_grads(net, train)
    opt = torch.optim.SGD(params, lr=args.lr, momentum=args.momentum, foreach=False)
    X = torch.cat((train["obs"], torch.nn.functional.one_hot(train["act"], A).float()), -1) if pairs else train["obs"]
    act, rew = train["act"].tolist(), train["rew"].tolist()
    n = 0
    with torch.no_grad():
        for _ in range(args.epochs):
            for i in torch.randperm(len(act), generator=gen).tolist():
                for p, g in zip(params, manual_grads(params, X[i], act[i], rew[i], pairs)):
                    p.grad = g
                opt.step()
                n += 1
            if after_pass is not None:
                with torch.enable_grad():
                    after_pass(_ + 1)
    return n


def fit_batches(net: QNetwork, train: dict, args: Args, gen: torch.Generator, opt_name: str, batch: int | None,
                steps: int | None = None) -> int:
    """Minibatches of ``batch`` (``epochs`` passes), or the full batch (``steps`` steps); loss ½·mean (Q - r)²."""
    params = list(net.parameters())
    opt = (torch.optim.SGD(params, lr=args.lr, momentum=args.momentum) if opt_name == "sgd"
           else torch.optim.Rprop(params, lr=args.lr))
    N = train["rew"].numel()
    if batch is None:
        order = [torch.arange(N)] * steps
    else:
        order = [perm[i:i + batch] for _ in range(args.epochs)
                 for perm in [torch.randperm(N, generator=gen)] for i in range(0, N, batch)]
    for idx in order:
        loss = 0.5 * ((q_taken(net, train["obs"][idx], train["act"][idx]) - train["rew"][idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return len(order)


# ---------------------------------------------------------------------------- measures
def held_out_mse(net: QNetwork, test: dict) -> float:
    q = q_all(net, test["obs"]).gather(1, test["act"][:, None])[:, 0]
    return float(((q - test["rew"]) ** 2).mean())


def ranking(q: torch.Tensor, r: torch.Tensor, mask: torch.Tensor) -> dict:
    """How ``q`` ``[n, 5]`` ranks the allowed actions against the true ``r`` ``[n, 5]``."""
    m = mask.float()
    cnt = m.sum(1, keepdim=True)
    qbar, rbar = (q * m).sum(1, keepdim=True) / cnt, (r * m).sum(1, keepdim=True) / cnt
    state_part = float(((qbar - rbar) ** 2 * cnt).sum() / m.sum())
    action_part = float((((q - qbar) - (r - rbar)) ** 2 * m).sum() / m.sum())
    q_spread = (((q - qbar) ** 2 * m).sum(1) / cnt[:, 0]).sqrt()
    r_spread = (((r - rbar) ** 2 * m).sum(1) / cnt[:, 0]).sqrt()
    # pairs (a, b) of allowed actions with different true r; a Q tie counts as half right
    dr, dq = r[:, :, None] - r[:, None, :], q[:, :, None] - q[:, None, :]
    both = mask[:, :, None] & mask[:, None, :] & (dr > 1e-6)
    right = torch.where(dq > 0, 1.0, torch.where(dq == 0, 0.5, 0.0))
    mine = (r[:, :, None] > 0) & (r[:, None, :] == 0)            # a move against a mine
    dist = (r[:, :, None] > 0) & (r[:, None, :] > 0)             # two moves: closer against farther

    def acc(sel):
        return float(right[sel].mean()) if bool(sel.any()) else float("nan")

    qm, rm = q.masked_fill(~mask, -float("inf")), r.masked_fill(~mask, -float("inf"))
    greedy = (qm == qm.amax(1, keepdim=True)) & mask             # the greedy set (ties broken at random)
    best = (rm >= rm.amax(1, keepdim=True) - 1e-6) & mask
    top = (greedy & best).sum(1).float() / greedy.sum(1)        # chance that the greedy pick is a best action
    ok = r_spread > 0
    return {"probe_mse": state_part + action_part, "state_part": state_part, "action_part": action_part,
            "pair_acc": acc(both), "pair_acc_mine": acc(both & mine), "pair_acc_dist": acc(both & dist),
            "top1": float(top.float().mean()), "spread_ratio": float((q_spread[ok] / r_spread[ok]).median())}


def greedy_eval(score, args: Args) -> dict:
    """Outcome rates of ``eval_trials`` fresh trials (one per field, same layouts for every policy).

    ``score(td, env) -> [B, 5]``: the values to maximise over allowed actions (ties at random).
    """
    env = make_env(args.eval_trials, seed=args.seed + 1000)
    gen = torch.Generator().manual_seed(args.seed + 2000)
    td = env.reset()
    for _ in range(env.max_steps):
        mask = td["agents", "action_mask"][:, 0]
        s = score(td, env).masked_fill(~mask, -float("inf"))
        best = (s == s.amax(1, keepdim=True)) & mask
        td["agents", "action"] = torch.where(best, torch.rand(best.shape, generator=gen), -1.0).argmax(1)[:, None]
        td = step_mdp(env.step(td))
        if bool(td["done"].all()):
            break
    outcome = td["agents", "outcome"][:, 0, 0]
    return {name: float((outcome == OUTCOMES.index(name)).float().mean()) for name in ("success", "mine", "timeout")}


def oracle_score(td, env) -> torch.Tensor:
    """The true immediate reward of each action in the current state (probe env), 0 for ended fields."""
    st = env.get_extra_state()["state"]
    ids = (st["_outcome"][:, 0] == ACTIVE).nonzero()[:, 0]
    score = torch.zeros(env.batch_size[0], A)
    if ids.numel():
        score[ids] = true_rewards({"mines": st["_mines"][ids], "target": st["_target"][ids], "pos": st["_pos"][ids],
                                   "heading": st["_heading"][ids], "obs": td["agents", "observation"][ids, 0]})
    return score


# ---------------------------------------------------------------------------- main
METHODS = [
    # key, label, architecture, how
    ("sgd_online", "BP: SGD lr 0.25 mom 0.5, 1 sample/update (paper's BP)", "state_action", "online"),
    ("sgd_mb32", "SGD lr 0.25 mom 0.5, minibatch 32", "state_action", "sgd_mb"),
    ("rprop_full", "Rprop lr 0.25, full batch", "state_action", "rprop_full"),
    ("rprop_mb32", "Rprop lr 0.25, minibatch 32", "state_action", "rprop_mb"),
    ("sgd_full", "SGD lr 0.25 mom 0.5, full batch (as many steps as Rprop)", "state_action", "sgd_full"),
    ("dqn_online", "DQN head (state -> 5 Q, linear), SGD 1 sample/update", "state", "online"),
]


def machine_line() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{cpu}, {os.cpu_count()} cores (load average {load:.1f} at the start: shared with other runs), "
            f"torch {torch.__version__}, {torch.get_num_threads()} thread")


def main(args: Args) -> list[dict]:
    torch.set_num_threads(1)
    machine = machine_line()
    t0 = time.perf_counter()
    data = collect(args)
    train, test = data["train"], data["test"]
    gen = torch.Generator().manual_seed(args.seed)
    probe_idx = torch.randperm(test["rew"].numel(), generator=gen)[:args.probe_states].sort().values
    r_probe = true_rewards({k: v[probe_idx] for k, v in test.items()})
    mask_probe = test["mask"][probe_idx]
    collect_s = time.perf_counter() - t0
    print(f"data: {train['rew'].numel()} train / {test['rew'].numel()} held-out transitions, "
          f"{probe_idx.numel()} probed states ({collect_s:.0f} s)", flush=True)

    # what the targets look like: how much of r's variance lies between actions of one state
    m = mask_probe.float()
    cnt = m.sum(1, keepdim=True)
    rbar = (r_probe * m).sum(1, keepdim=True) / cnt
    within = float(((r_probe - rbar) ** 2 * m).sum() / m.sum())
    total = float(((r_probe - (r_probe * m).sum() / m.sum()) ** 2 * m).sum() / m.sum())
    moves = r_probe[mask_probe & (r_probe > 0) & (r_probe < 1)]
    stats = {"r_var": total, "r_within_var": within, "r_mean": float(test["rew"].mean()),
             "mine_share": float((test["rew"] == 0).float().mean()), "target_share": float((test["rew"] == 1).float().mean()),
             "move_r_median": float(moves.median())}

    rows, curve = [], []
    ref = ranking(rbar.expand_as(r_probe).clone(), r_probe, mask_probe)  # an action-blind perfect state fit
    rnd = greedy_eval(lambda td, env: torch.zeros(env.batch_size[0], A), args)
    orc_t = time.perf_counter()
    orc = greedy_eval(oracle_score, args)
    rows.append(dict(key="random", label="random policy (allowed actions)", updates=0, passes=0, mse=float("nan"),
                     **{k: float("nan") for k in ref}, **rnd, wall_s=0.0))
    rows.append(dict(key="oracle", label="greedy on the true r (one-step oracle)", updates=0, passes=0, mse=0.0,
                     **ranking(r_probe, r_probe, mask_probe), **orc, wall_s=time.perf_counter() - orc_t))
    rows.append(dict(key="state_only", label="reference: exact state mean of r, no action information",
                     updates=0, passes=0, mse=float("nan"), **ref, success=float("nan"), mine=float("nan"),
                     timeout=float("nan"), wall_s=0.0))
    for key, label, arch, how in METHODS:
        net = make_net(args, arch)
        q0 = q_all(net, train["obs"][:64]).gather(1, train["act"][:64, None])[:, 0]
        assert torch.allclose(q0, q_taken(net, train["obs"][:64], train["act"][:64]).detach(), atol=1e-6)
        order = torch.Generator().manual_seed(args.seed + 1)
        t = time.perf_counter()
        n_train = train["rew"].numel()
        if how == "online":
            def after_pass(k, net=net, key=key):
                t_eval = time.perf_counter()
                rank_k = ranking(q_all(net, test["obs"][probe_idx]), r_probe, mask_probe)
                ev_k = greedy_eval(lambda td, env: q_all(net, td["agents", "observation"][:, 0]), args)
                curve.append(dict(key=key, passes=k, updates=k * train["rew"].numel(), mse=held_out_mse(net, test),
                                  pair_acc=rank_k["pair_acc"], top1=rank_k["top1"], **ev_k,
                                  eval_s=time.perf_counter() - t_eval))
            updates = fit_online_sgd(net, train, args, order, after_pass)
            passes = args.epochs
        elif how in ("sgd_mb", "rprop_mb"):
            updates = fit_batches(net, train, args, order, how.split("_")[0], args.batch)
            passes = args.epochs
        else:
            updates = fit_batches(net, train, args, order, how.split("_")[0], None, args.full_batch_steps)
            passes = args.full_batch_steps
        wall = time.perf_counter() - t - eval_s(curve, key)
        mse = held_out_mse(net, test)
        rank = ranking(q_all(net, test["obs"][probe_idx]), r_probe, mask_probe)
        ev = greedy_eval(lambda td, env, net=net: q_all(net, td["agents", "observation"][:, 0]), args)
        if not all(torch.isfinite(p).all() for p in net.parameters()):
            label += " (diverged: non-finite weights)"
        rows.append(dict(key=key, label=label, updates=updates, passes=passes, mse=mse, **rank, **ev, wall_s=wall))
        print(f"{key}: {updates} updates, held-out MSE {mse:.5f}, pair acc {rank['pair_acc']:.3f}, "
              f"success {ev['success']:.3f} ({wall:.0f} s; n_train {n_train})", flush=True)
    total_s = time.perf_counter() - t0
    write(args, rows, curve, stats, machine, total_s, train["rew"].numel(), test["rew"].numel(),
          probe_idx.numel())
    return rows


def eval_s(curve: list[dict], key: str) -> float:
    """Seconds spent in the per-pass evaluations of ``key`` (not part of its fit time)."""
    return sum(c["eval_s"] for c in curve if c["key"] == key)


def fmt(x: float, d: int = 3) -> str:
    return "–" if math.isnan(x) else f"{x:.{d}f}"


def write(args: Args, rows: list[dict], curve: list[dict], stats: dict, machine: str, total_s: float, n_train: int, n_test: int,
          n_probe: int) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    L = [
        "# Offline fit of Q(s, a) = r: can the BP baseline's optimizer rank the actions?", "",
        f"Command: `{args.command}` (script: `examples/minefield_offline_fit.py`). Machine: {machine}. "
        f"Total wall time {total_s:.0f} s.", "",
        f"Data: {n_train} training and {n_test} held-out transitions (the last 10% of {args.fields} fields, "
        f"{args.steps} steps each) of the uniformly random policy over allowed actions, 1 vehicle, 16x16 field, "
        f"10 mines, immediate reward; target Q = r (γ = 0). Every network has {args.hidden} sigmoid hidden units; "
        f"the (state, action) networks start from the same weights, and each method sees the data in the same "
        f"order. Online and minibatch methods: {args.epochs} passes; full-batch methods: {args.full_batch_steps} "
        f"steps. Greedy evaluation: {args.eval_trials} fresh trials, the same layouts for every row, allowed "
        f"actions only, ties at random.", "",
        f"The targets: mean r {stats['r_mean']:.3f}, {stats['mine_share']:.1%} of the steps hit a mine (r = 0), "
        f"{stats['target_share']:.2%} reach the target (r = 1), the median r of a move is "
        f"{stats['move_r_median']:.3f}. Over the probed states' allowed actions r has variance "
        f"{stats['r_var']:.5f}, of which {stats['r_within_var']:.5f} "
        f"({stats['r_within_var'] / stats['r_var']:.0%}) lies between the actions of one state.", "",
        "| method | updates | passes | held-out MSE | greedy success | mine | time-out | fit wall s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        if r["key"] == "state_only":
            continue
        L.append(f"| {r['label']} | {r['updates']} | {r['passes']} | {fmt(r['mse'], 5)} | {fmt(r['success'])} | "
                 f"{fmt(r['mine'])} | {fmt(r['timeout'])} | {r['wall_s']:.0f} |")
    L += ["", f"Action ranking on {n_probe} held-out states, each re-created in a probe env and stepped with every "
          "action (true r of every allowed action). Probe MSE = state part (error of the mean Q over the state's "
          "allowed actions) + action part (error of each action's deviation from that mean). *pairs*: pairwise "
          "ranking accuracy over allowed action pairs with different true r (a Q tie counts ½), all pairs, "
          "move vs mine, and move vs move (closer vs farther); *top-1*: chance that the greedy action (ties at random) is a best one; "
          "*spread*: median over states of std_a Q / std_a r.", "",
          "| method | probe MSE | state part | action part | pairs | move vs mine | move vs move | top-1 | spread |",
          "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        if r["key"] == "random":
            continue
        L.append(f"| {r['label']} | {fmt(r['probe_mse'], 5)} | {fmt(r['state_part'], 5)} | "
                 f"{fmt(r['action_part'], 5)} | {fmt(r['pair_acc'])} | {fmt(r['pair_acc_mine'])} | "
                 f"{fmt(r['pair_acc_dist'])} | {fmt(r['top1'])} | {fmt(r['spread_ratio'], 2)} |")
    labels = {r["key"]: r["label"] for r in rows}
    L += ["", "The one-sample-per-update learners after each pass over the training data (the online BP runs of "
          "Figs. 8-9 make at most 90,000 updates, one per step of 3000 trials of at most 30 steps: one to two passes' worth).", "",
          "| method | passes | updates | held-out MSE | pairs | top-1 | greedy success | mine | time-out |",
          "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for c in curve:
        L.append(f"| {labels[c['key']]} | {c['passes']} | {c['updates']} | {fmt(c['mse'], 5)} | {fmt(c['pair_acc'])} "
                 f"| {fmt(c['top1'])} | {fmt(c['success'])} | {fmt(c['mine'])} | {fmt(c['timeout'])} |")
    (out / "offline_fit.md").write_text("\n".join(L) + "\n")
    cols = ["key", "label", "updates", "passes", "mse", "success", "mine", "timeout", "probe_mse", "state_part",
            "action_part", "pair_acc", "pair_acc_mine", "pair_acc_dist", "top1", "spread_ratio", "wall_s"]
    with open(out / "offline_fit.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([r[c] if isinstance(r[c], str) else (f"{r[c]:.6g}" if isinstance(r[c], float) else r[c])
                        for c in cols])
    print("\n".join(L))


def parse() -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name in ("fields", "steps", "epochs", "full_batch_steps", "batch", "hidden", "probe_states", "eval_trials",
                 "seed"):
        p.add_argument("--" + name.replace("_", "-"), type=int, default=getattr(d, name))
    p.add_argument("--out", default=None, help=f"results folder (default {d.out}; --tiny: a temp dir)")
    p.add_argument("--tiny", action="store_true", help="a smoke run at a very small size, in a temp dir")
    a = p.parse_args()
    kw = {name: getattr(a, name) for name in ("fields", "steps", "epochs", "full_batch_steps", "batch", "hidden",
                                              "probe_states", "eval_trials", "seed")}
    for name, value in kw.items():
        if name != "seed" and value < 1:
            p.error(f"--{name.replace('_', '-')}={value} must be an int >= 1")
    if a.tiny:
        kw.update(fields=20, steps=40, epochs=1, full_batch_steps=10, probe_states=50, eval_trials=40)
    out = a.out or (tempfile.mkdtemp(prefix="offline_fit_") if a.tiny else d.out)
    import sys
    return Args(**kw, out=out, command=" ".join(["python", "examples/minefield_offline_fit.py", *sys.argv[1:]]))


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main(parse())
