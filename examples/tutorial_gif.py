"""Tutorial: watch a trained team, as GIFs of its greedy play.

Loads the env and the learner of a finished (or checkpointed) minefield or pursuit run folder
(:meth:`Trainer.from_run`), plays ``--trials`` greedy trials per field (no exploration, no
learning) and writes under ``--out`` (default ``RUN/gifs``):

* ``success.gif``: the first trial the team won (every vehicle reached the target; the
  predators captured the prey), if any;
* ``failure_<kind>.gif``: the first trial that failed that way, for each kind that occurred
  (minefield: ``mine``, ``collision``, ``timeout``, the first in that order that a vehicle met;
  pursuit: ``collision``, ``escape``, ``timeout``);
* ``greedy_play.md``: the trials per kind and the GIFs written.

On the minefield each vehicle has its own colour (grey once it ended), mines are black and the
target is green; on pursuit the prey is red, the black dot is the CAT cell and the shaded
border is where the prey escapes.

Usage::

    torchrl-falcon train agents=4 trials=300 out=runs/team    # about 2 minutes
    python examples/tutorial_gif.py runs/team
    python examples/tutorial_gif.py runs/pursuit_figs12_14/cat --trials 20 --out /tmp/gifs
    python examples/tutorial_gif.py --tiny        # trains a tiny run first, in a temp dir
"""
from __future__ import annotations

import argparse
import os
import tempfile
from collections import Counter
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from torchrl_falcon.envs import OUTCOMES, PURSUIT_OUTCOMES, write_gif
from torchrl_falcon.trainers import Trainer


def trial_kind(env_name: str, final) -> list[str]:
    """What each ended field's trial was, from its ``("next", ...)`` output: ``success`` or
    the failure's kind."""
    if env_name == "pursuit":
        return [PURSUIT_OUTCOMES[int(o)] for o in final["outcome"][:, 0]]  # the team's outcome
    kinds = []
    for row in final["agents", "outcome"][..., 0]:  # [K] per field: each vehicle's outcome
        met = {OUTCOMES[int(o)] for o in row}
        kinds.append(next((k for k in ("mine", "collision", "timeout") if k in met), "success"))
    return kinds


def play(run: str | Path, out: str | Path, trials: int = 10, fps: float = 3.0, cell: int = 16) -> Counter:
    """Play ``trials`` greedy trials per field of run folder ``run``; write the GIFs and the
    table under ``out``; return the trials per kind."""
    run, out = Path(run), Path(out)
    trainer = Trainer.from_run(run)
    if trainer.cfg.env not in ("minefield", "pursuit"):
        raise ValueError(f"{run} is a {trainer.cfg.env!r} run; this tutorial renders minefield and pursuit runs")
    env, policy = trainer.env, trainer.learner.policy
    B = env.batch_size[0]
    out.mkdir(parents=True, exist_ok=True)
    counts: Counter = Counter()
    written: dict[str, str] = {}
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(trials):
            td = env.reset()
            frames = [[env.render(env_index=b, cell=cell)] for b in range(B)]
            ended = torch.zeros(B, dtype=torch.bool)
            while not ended.all():
                td = env.step(policy(td))
                for b in (~ended).nonzero()[:, 0].tolist():
                    frames[b].append(env.render(env_index=b, cell=cell))
                now = td["next", "done"][:, 0] & ~ended
                for b, kind in zip(now.nonzero()[:, 0].tolist(), trial_kind(trainer.cfg.env, td["next"][now])):
                    counts[kind] += 1
                    name = "success" if kind == "success" else f"failure_{kind}"
                    if name not in written:
                        written[name] = write_gif(frames[b], str(out / f"{name}.gif"), fps=fps)
                ended |= now
                td = step_mdp(td)
    total = sum(counts.values())
    lines = [f"# Greedy play of `{run}`", "",
             f"{trainer.cfg.env}, {trainer.cfg.learner}; {trials} trials per field × {B} fields. "
             f"Command: `python examples/tutorial_gif.py {run} --trials {trials}`.", "",
             "| trial | trials | share | GIF |", "|---|---:|---:|---|"]
    for kind, n in counts.most_common():
        name = "success" if kind == "success" else f"failure_{kind}"
        lines.append(f"| {kind} | {n} | {n / total:.1%} | `{name}.gif` |")
    (out / "greedy_play.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", nargs="?", help="a minefield or pursuit run folder with a checkpoint")
    parser.add_argument("--trials", type=int, default=10, help="greedy trials per field (default 10)")
    parser.add_argument("--out", help="output folder (default RUN/gifs)")
    parser.add_argument("--fps", type=float, default=3.0)
    parser.add_argument("--tiny", action="store_true", help="train a tiny run in a temp dir, then play it")
    a = parser.parse_args()
    if a.trials < 1:
        parser.error(f"--trials={a.trials} must be >= 1")
    if a.tiny:
        from torchrl_falcon.trainers.sweep import run_one

        tmp = Path(tempfile.mkdtemp(prefix="tutorial_gif_"))
        run_one(["agents=2", "trials=4", "seeds=2", "window=2", "progress=false", "logging.figures=false",
                 f"out={tmp / 'run'}"], verbose=False)
        a.run, a.out, a.trials = str(tmp / "run"), str(tmp / "gifs"), 2
    if a.run is None:
        parser.error("give a run folder, or --tiny")
    play(a.run, a.out or Path(a.run) / "gifs", a.trials, a.fps)


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
