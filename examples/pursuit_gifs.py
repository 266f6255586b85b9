"""GIFs of a trained pursuit team: one capture and one failure of each kind, from greedy play.

Loads the learner of a finished (or checkpointed) pursuit run folder, plays ``--trials``
greedy trials per field (no exploration, no learning; ties broken by the policy's own rule),
counts the outcomes and writes under ``--out`` (default ``docs/results/pursuit/gifs/<run>``):

* ``capture.gif``: the first capture, if any;
* ``failure_collision.gif``, ``failure_escape.gif``, ``failure_timeout.gif``: the first
  trial that ended that way, for each kind that occurred;
* ``greedy_play.md``: the outcome counts and which GIFs were written.

Predators have their own colours (grey once the trial ended), the prey is red, the black
dot is the CAT cell and the shaded border is where the prey escapes.

Usage::

    python examples/pursuit_gifs.py runs/pursuit_figs12_14/cat
    python examples/pursuit_gifs.py runs/pursuit_figs12_14/cat --trials 20 --out /tmp/gifs
    python examples/pursuit_gifs.py --tiny        # trains a tiny run first, in a temp dir
"""
from __future__ import annotations

import argparse
import os
import tempfile
from collections import Counter
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def play(run: str | Path, out: str | Path, trials: int = 10, fps: float = 3.0, cell: int = 16) -> Counter:
    from tensordict.nn import InteractionType, set_interaction_type
    from torchrl.envs.utils import step_mdp

    from torchrl_falcon.envs._grid import write_gif
    from torchrl_falcon.envs.pursuit import OUTCOMES, SUCCESS
    from torchrl_falcon.trainers.trial_loop import Trainer

    run, out = Path(run), Path(out)
    trainer = Trainer.from_run(run)  # the env and the learner, loaded from the checkpoint
    cfg = trainer.cfg
    if cfg.env != "pursuit":
        raise ValueError(f"{run} is a {cfg.env!r} run; this script plays pursuit runs")
    env, policy = trainer.env, trainer.learner.policy
    B = env.batch_size[0]
    out.mkdir(parents=True, exist_ok=True)
    counts: Counter = Counter()
    written: dict[str, str] = {}
    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        for _ in range(trials):
            td = env.reset()
            frames = [[env.render(env_index=b, cell=cell)] for b in range(B)]
            ended = torch.zeros(B, dtype=torch.bool)
            while not ended.all():
                td = env.step(policy(td))
                for b in (~ended).nonzero()[:, 0].tolist():
                    frames[b].append(env.render(env_index=b, cell=cell))
                now = td["next", "done"][:, 0] & ~ended
                for b in now.nonzero()[:, 0].tolist():
                    code = int(td["next", "outcome"][b, 0])
                    name = "capture" if code == SUCCESS else f"failure_{OUTCOMES[code]}"
                    counts[OUTCOMES[code]] += 1
                    if name not in written:
                        written[name] = write_gif(frames[b], str(out / f"{name}.gif"), fps=fps)
                ended |= now
                td = step_mdp(td)
    total = sum(counts.values())
    lines = [f"# Greedy play of `{run.name}` ({total} trials: {trials} per field × {B} fields)", "",
             f"Run: `{run}`; learner `{cfg.learner}`, state `{cfg.env_options.state}`, "
             f"{cfg.env_options.num_predators} predators, {cfg.env_options.size}×{cfg.env_options.size}, prey "
             f"`{cfg.env_options.prey_policy}`, move order `{cfg.env_options.move_order}`, capture needs "
             f"{cfg.env_options.capture_neighbours or 8} neighbours held. "
             f"Command: `python examples/pursuit_gifs.py {run} --trials {trials}`.", "",
             "| outcome | trials | share | GIF |", "|---|---:|---:|---|"]
    for code in OUTCOMES[1:]:
        name = "capture" if code == "success" else f"failure_{code}"
        gif = f"`{name}.gif`" if name in written else "–"
        lines.append(f"| {code} | {counts[code]} | {counts[code] / max(total, 1):.1%} | {gif} |")
    if "capture" not in written:
        lines += ["", "No greedy trial of this run ended in a capture, so there is no `capture.gif`."]
    (out / "greedy_play.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", nargs="?", help="a pursuit run folder with a checkpoint")
    parser.add_argument("--trials", type=int, default=10, help="greedy trials per field")
    parser.add_argument("--out", help="output folder (default docs/results/pursuit/gifs/<run name>)")
    parser.add_argument("--fps", type=float, default=3.0)
    parser.add_argument("--tiny", action="store_true", help="train a tiny run in a temp dir, then play it")
    a = parser.parse_args()
    if a.trials < 1:
        parser.error(f"--trials={a.trials} must be >= 1")
    if a.tiny:
        from torchrl_falcon.trainers.sweep import run_one

        tmp = Path(tempfile.mkdtemp(prefix="pursuit_gifs_"))
        run_one(["config=pursuit_cat", "env.num_predators=3", "env.size=8", "trials=4", "seeds=2", "window=2",
                 "progress=false", "logging.figures=false", f"out={tmp / 'run'}"], verbose=False)
        a.run, a.out, a.trials = str(tmp / "run"), str(tmp / "gifs"), 2
    if a.run is None:
        parser.error("give a run folder, or --tiny")
    play(a.run, a.out or ROOT / "docs" / "results" / "pursuit" / "gifs" / Path(a.run).name, a.trials, a.fps)


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
