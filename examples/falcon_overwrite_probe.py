"""How often TD-FALCON's overwrite rule fires: short runs that count the learns it stopped.

The overwrite rule (``learner.overwrite_on_state_match``, the lab code's) replaces a node
whose state template matches the input perfectly but fails another vigilance test. A
perfect fuzzy-ART match ``|x ∧ w| / |x| = 1`` needs ``w ≥ x``, which for a complement-coded
template means that the node's box is the single point ``x``: a node that has absorbed
more than one state can never match perfectly. This script trains a few short runs and
reads FusionART's ``overwrites`` counter (learns stopped by the rule, per network):

* the lab set on the minefield (state vigilance 0.2, match tracking), with the rule as
  the notes word it (``overwrite_match=state``) and with ``overwrite_match=state_action``;
* the 2-predator pursuit game of ``examples/pursuit_value_learning.py`` with exact state
  vigilance (ρ = (1, 1, 0.9)), where nodes stay points.

Writes ``docs/results/overwrite_probe.md`` and prints the table.

Usage::

    python examples/falcon_overwrite_probe.py               # 300 trials, 4 seeds per row (a few minutes)
    python examples/falcon_overwrite_probe.py --tiny        # smoke run in a temporary folder
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the small pursuit game of examples/pursuit_value_learning.py.
SMALL_PURSUIT = ["config=pursuit_cat", "env.num_predators=2", "env.size=8", "env.prey_policy=stationary",
                 "env.move_order=predators_first", "env.capture_neighbours=2", "learner.rho=1,1,0.9",
                 "learner.overwrite_on_state_match=true"]

#: (row, overrides).
ROWS = [
    ("minefield, lab set, 1 AV", ["config=minefield_immediate", "learner.params=lab", "agents=1"]),
    ("minefield, lab set, 1 AV, overwrite_match=state_action",
     ["config=minefield_immediate", "learner.params=lab", "agents=1", "learner.overwrite_match=state_action"]),
    ("minefield, lab set, 4 AV", ["config=minefield_immediate", "learner.params=lab", "agents=4"]),
    ("pursuit 2 predators 8×8, ρ = (1, 1, 0.9) + overwrite", SMALL_PURSUIT),
    ("pursuit 2 predators 8×8, ρ = (1, 1, 0.9) + overwrite, overwrite_match=state_action",
     [*SMALL_PURSUIT, "learner.overwrite_match=state_action"]),
]


def probe(items: list[str]) -> dict:
    from torchrl_falcon.trainers.sweep import config_of
    from torchrl_falcon.trainers.trial_loop import Trainer

    trainer = Trainer(config_of(items))
    summary = trainer.train()
    net = trainer.learner.policy.net
    learns = trainer.progress.agent_steps
    return dict(learns=learns, overwrites=int(net.overwrites.sum()), nodes=summary["nodes"],
                success=summary["success"], success_std=summary["success_std"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=300)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "docs" / "results" / "overwrite_probe.md"))
    parser.add_argument("--tiny", action="store_true", help="4 trials, 2 seeds, in a temporary folder")
    a = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="overwrite_probe_"))
    trials, seeds, window = (4, 2, 2) if a.tiny else (a.trials, a.seeds, 100)
    out = tmp / "overwrite_probe.md" if a.tiny else Path(a.out)
    lines = ["# How often the overwrite rule fires", "",
             f"Each row trains {trials} trials on {seeds} seeds (batched, base seed {a.seed}) and counts the "
             "learns that the overwrite rule stopped, over all agent networks. Success is the last "
             f"{window}-trial window. Command: `python examples/falcon_overwrite_probe.py"
             f"{'' if (trials, seeds) == (300, 4) else f' --trials {trials} --seeds {seeds}'}`.", "",
             "| run | learns | overwrites | per 1,000 learns | nodes/agent | success |",
             "|---|---:|---:|---:|---:|---|"]
    print("\n".join(lines[-2:]), flush=True)
    for i, (name, items) in enumerate(ROWS):
        r = probe([*items, f"trials={trials}", f"seeds={seeds}", f"seed={a.seed}", f"window={window}",
                   "threads=1", "progress=false", "logging.figures=false", f"out={tmp / str(i)}"])
        row = (f"| {name} | {r['learns']:,} | {r['overwrites']:,} | {1000 * r['overwrites'] / max(r['learns'], 1):.2f} "
               f"| {r['nodes']:.1f} | {r['success']:.3f} ± {r['success_std']:.3f} |")
        print(row, flush=True)
        lines.append(row)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
