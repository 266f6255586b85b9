"""What the trained TD-FALCON networks of run folders hold: how many actions share a state template.

Loads each run's learner from its checkpoint and, per agent network, groups the committed
nodes by their state template (rounded to 1e-3). It reports, averaged over the networks:
nodes, distinct state templates, and templates held by nodes of more than one action. A
second table describes the value templates: how many are points, how many read 0, and
(minefield) from how far away the step utility they read came.

Read it only for networks whose nodes stay near points (a high state vigilance, as in the
pursuit runs). Fuzzy AND shrinks each template to the box of the states it absorbed, so
in a network that generalizes (the minefield lab set, state vigilance 0.2) two nodes share
a template only if they absorbed exactly the same states: there one action per template
says nothing about how many actions a state can tell apart
(``docs/results/minefield.md``, "A lead that did not hold").

Writes ``--out`` (default ``docs/results/node_census.md``) and prints the table.

Usage::

    python examples/falcon_node_census.py runs/minefield_figs3_5/lab_immediate_1av runs/pursuit_figs12_14/cat
    python examples/falcon_node_census.py --tiny
"""
from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def census(run: str | Path) -> dict:
    from torchrl_falcon.trainers.trial_loop import Trainer

    run = Path(run)
    trainer = Trainer.from_run(run)  # the learner, loaded from the checkpoint
    cfg = trainer.cfg
    if cfg.learner != "td_falcon":
        raise ValueError(f"{run} is a {cfg.learner!r} run; the census reads TD-FALCON networks")
    net = trainer.learner.policy.net
    states, actions, counts = net.weights_0, net.weights_1, net.num_committed
    values = net.weights_2  # complement-coded (lo, 1 - hi): the interval of values a node absorbed
    G = states.shape[0]
    nodes = templates = shared = 0
    lo = torch.cat([values[g, :int(counts[g]), 0] for g in range(G)])
    width = torch.cat([1 - values[g, :int(counts[g]), 1] for g in range(G)]) - lo
    inner = lo[(lo > 1e-6) & (lo < 0.99)]
    far = float(((1 / inner - 1).round() >= 10).float().mean()) if inner.numel() else float("nan")
    value = dict(point=float((width < 0.01).float().mean()), width=float(width.median()),
                 zero=float((lo <= 1e-6).float().mean()), one=float((lo >= 0.99).float().mean()), far=far)
    for g in range(G):
        k = int(counts[g])
        held: dict[tuple, set] = {}
        for i in range(k):
            key = tuple((states[g, i] * 1000).round().int().tolist())
            held.setdefault(key, set()).add(int(actions[g, i].argmax()))
        nodes, templates = nodes + k, templates + len(held)
        shared += sum(len(a) > 1 for a in held.values())
    return dict(run=str(run), env=cfg.env, params=cfg.learner_options.params, nodes=nodes / G,
                templates=templates / G, shared=shared / G, networks=G, **value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="*", help="TD-FALCON run folders with a checkpoint")
    parser.add_argument("--out", default=str(ROOT / "docs" / "results" / "node_census.md"))
    parser.add_argument("--tiny", action="store_true", help="train a tiny run in a temp dir, then count it")
    a = parser.parse_args()
    if a.tiny:
        from torchrl_falcon.trainers.sweep import run_one

        tmp = Path(tempfile.mkdtemp(prefix="node_census_"))
        run_one(["config=minefield_immediate", "learner.params=lab", "agents=2", "trials=4", "seeds=2", "window=2", "progress=false",
                 "logging.figures=false", f"out={tmp / 'run'}"], verbose=False)
        a.runs, a.out = [str(tmp / "run")], str(tmp / "node_census.md")
    if not a.runs:
        parser.error("give run folders, or --tiny")
    rows = [census(r) for r in a.runs]
    lines = ["# TD-FALCON node census: how many actions share a state template", "",
             "Per agent network, averaged over the networks of each run: committed nodes, distinct state "
             "templates (rounded to 1e-3), and templates held by nodes of more than one action. Command: "
             f"`python examples/falcon_node_census.py {' '.join(a.runs)}`.", "",
             "| run | env | parameter set | networks | nodes | distinct state templates | templates with > 1 action |",
             "|---|---|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| `{r['run']}` | {r['env']} | {r['params']} | {r['networks']} | {r['nodes']:.1f} | "
                     f"{r['templates']:.1f} | {r['shared']:.1f} |")
    lines += ["", "Value templates, over all nodes of each run. A node's value template is the interval "
              "`[lo, hi]` of the values it absorbed (eq. 5 with β = 1), and Q is read from `lo`. \"Point\": "
              "interval width below 0.01. For the minefield, `lo` strictly between 0 and 0.99 is a step "
              "utility `U = 1/(1 + d)` under `Q = r`, and the last column is the share of those with "
              "`d ≥ 10` cells (for a TD target or the pursuit reward it has no such meaning).", "",
              "| run | point nodes | median width | reading 0 | reading ≥ 0.99 | other lo with 1/lo − 1 ≥ 10 |",
              "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| `{r['run']}` | {r['point']:.1%} | {r['width']:.3f} | {r['zero']:.1%} | {r['one']:.1%} | "
                     f"{r['far']:.1%} |")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
