"""A large TD-FALCON team's step with and without its speed paths: copies of one run stepped in turn in one process.

The Figs. 12-14 all-bearing team grows to ~9,000 nodes per agent by trial 4,400 and ~17,000 by
10,000; no run folder that large is kept. This loads a finished run folder once per side,
repeats each network's committed nodes ``--copies`` times in each (so a 2,000-node team holds
10,000; the copies tie with their originals, which then win), and sets up these sides (``--sides``
picks some, by name; ``this`` is always first):

* ``this``: this code;
* ``unpatched``: each acting step's readout computed afresh (``FusionART.patch_readout = False``)
  instead of brought up to date from the target's readout of the same state before the learn
  (which this code does from ``fusion_art_since.PATCHED_ABOVE`` networks × rows);
* ``rewritten``: the patched readout, but reading afresh every network whose winner for some action is
  the node the learn rewrote (session 34's first rule), instead of only those whose rewritten
  winner's value fell: the readout's kept winner values are replaced by ``+inf``;
* ``outofplace``: each channel's choice term and its sum into ``T`` as new tensors
  (``γ * o / (α + |w|)``, ``T + term``) instead of divided and added in place;
* ``summed``: without the grouped readout (``FusionART.grouped_readout = False``: the
  ``[G, A, N]`` sum);
* ``rows``: with the previous row mask and match: a ``[G, N]`` mask built and applied by ``where`` on
  every choice (``_kept(T, _valid_rows(...))``) instead of ``FusionART._mask_rows`` writing
  ``-inf`` into the few columns that can need it, and each match through a ``where`` even
  where no query is empty (the previous ``_add_channel``, bound to that network only).

Each side trains on from the checkpoint in blocks of ``--steps`` collector batches, the sides
in turn (the order reversed every other round). All sides pick the same nodes, so they follow
one trajectory and replay each other's blocks; a change of load on the machine hits them
alike. The table gives the mean ms per batch (one env step of every seed and agent, its learn
included) and checks that every side ended with the same nodes and weights.

Run: ``python benchmarks/bench_large_team.py RUN [--copies 5] [--steps 8] [--blocks 12] [--sides this,unpatched]
[--out FILE]``,
with ``RUN`` a finished pursuit run folder, e.g. ``torchrl-falcon train config=pursuit_all_bearing
env.move_order=predators_first trials=500 seeds=10 seed=0 window=100 threads=1 progress=false
out=runs/bench_allbearing_spec_500``.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
import types
from pathlib import Path

import torch

from _machine import cpu_name, emit, load_average  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from torchrl_falcon.modules.fusion_art import _kept
from torchrl_falcon.trainers.trial_loop import Trainer


def inflate(net, copies: int) -> None:
    """Repeat each network's committed nodes ``copies`` times, in place (1: as they are)."""
    if copies == 1:
        return
    n = net.num_committed.clone()
    net._resize(int(n.max()) * copies + 2048)
    with torch.no_grad():
        for w in net.weights:
            for g, ng in enumerate(n.tolist()):
                w[g, ng:copies * ng] = w[g, :ng].repeat(copies - 1, 1)
    net.num_committed.copy_(n * copies)


def previous_mask(self, T, rows, nets=None):
    """The row mask before ``_mask_rows``: a ``[S, rows]`` mask, then a ``where``."""
    return _kept(T, self._valid_rows(rows, T.ndim, nets=nets))


def out_of_place_term(self, T, k, overlap, norm_w):
    """``T`` plus channel ``k``'s choice term, both as new tensors (before they were made in place)."""
    if self.gamma[k] > 0:
        term = self.gamma[k] * overlap / (self.alpha[k] + norm_w)
        T = term if T is None else T + term
    return T


def previous_add_channel(self, T, matches, k, overlap, norm_w, x):
    """``_add_channel`` before the match's ``where`` was skipped where no ``|x|`` is 0."""
    T = out_of_place_term(self, T, k, overlap, norm_w)
    if matches is not None:
        norm_x = x.sum(-1, keepdim=True)
        matches.append(torch.where(norm_x > 0, overlap / norm_x.clamp_min(1e-30), 1.0))
    return T


def unpatched(net) -> None:
    net.patch_readout = False


def every_rewritten(net) -> None:
    net.patch_readout = True
    orig = net._action_winners

    def winners(*args, **kwargs):
        out = orig(*args, **kwargs)
        c = net._winners_cache
        if c is not None and c[4] is not None:  # (key, nets, x, (J, rows), winner values)
            net._winners_cache = (*c[:4], torch.full_like(c[4], float("inf")))
        return out

    net._action_winners = winners


def out_of_place_add_channel(self, T, matches, k, overlap, norm_w, x):
    """``_add_channel`` before its division and sum were made in place."""
    T = out_of_place_term(self, T, k, overlap, norm_w)
    if matches is not None:
        norm_x = x.sum(-1, keepdim=True)
        ratio = overlap / norm_x.clamp_min(1e-30)
        matches.append(ratio if bool((norm_x > 0).all()) else torch.where(norm_x > 0, ratio, 1.0))
    return T


def out_of_place(net) -> None:
    net._add_channel = types.MethodType(out_of_place_add_channel, net)


def summed(net) -> None:
    net.grouped_readout = False


def previous_rows(net) -> None:
    net._mask_rows = types.MethodType(previous_mask, net)
    net._add_channel = types.MethodType(previous_add_channel, net)


#: name -> (label, what the side changes)
SIDES = {"this": ("this code", None),
         "unpatched": ("each acting readout computed afresh (`patch_readout=False`)", unpatched),
         "rewritten": ("every rewritten winner read afresh (its value not compared)", every_rewritten),
         "outofplace": ("each choice term and its sum as new tensors", out_of_place),
         "summed": ("without the grouped readout (summed `[G, A, N]`)", summed),
         "rows": ("with the previous row mask and match `where`", previous_rows)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", help="a finished TD-FALCON run folder (config.json and checkpoint/)")
    parser.add_argument("--copies", type=int, default=5)
    parser.add_argument("--steps", type=int, default=8, help="collector batches per block")
    parser.add_argument("--blocks", type=int, default=12, help="blocks of each side")
    parser.add_argument("--sides", default=",".join(SIDES), help=f"comma-separated sides of {list(SIDES)}")
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    args = parser.parse_args()
    names = ["this"] + [s for s in args.sides.split(",") if s != "this"]
    bad = sorted(set(names) - set(SIDES))
    if bad or len(names) < 2:
        parser.error(f"--sides={args.sides!r}: unknown {bad} or nothing to compare; valid are {list(SIDES)}")
    chosen = [SIDES[s] for s in names]
    for name in ("copies", "steps", "blocks"):
        if getattr(args, name) < 1:
            parser.error(f"--{name}={getattr(args, name)} must be >= 1")
    if not (Path(args.run) / "checkpoint").is_dir():
        parser.error(f"{args.run!r} is not a run folder with a checkpoint")
    tmp = Path(tempfile.mkdtemp())
    sides = []
    try:
        for i, (_, change) in enumerate(chosen):
            shutil.copytree(args.run, tmp / str(i))
            trainer = Trainer.from_run(tmp / str(i))
            net = trainer.learner.policy.net
            before = net.num_committed.float().mean().item()
            inflate(net, args.copies)
            if change is not None:
                change(net)
            it = iter(trainer.collector)
            for _ in range(2):  # warm-up: caches built at the new size
                trainer.learner.update(next(it))
            sides.append((trainer, it))
        total = [0.0] * len(sides)
        for block in range(args.blocks):
            for i in (range(len(sides)) if block % 2 == 0 else reversed(range(len(sides)))):
                trainer, it = sides[i]
                start = time.perf_counter()
                for _ in range(args.steps):
                    trainer.learner.update(next(it))
                total[i] += time.perf_counter() - start
        nets = [trainer.learner.policy.net for trainer, _ in sides]
        after = nets[0].num_committed.float().mean().item()
        same = all(torch.equal(nets[0].num_committed, n.num_committed) and all(
            torch.equal(a, b) for a, b in zip(nets[0].weights, n.weights, strict=True)) for n in nets[1:])
    finally:
        for trainer, _ in sides:
            trainer.collector.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    ms = [1e3 * t / (args.blocks * args.steps) for t in total]
    lines = [f"Machine: {cpu_name()}; {os.cpu_count()} cores; torch {torch.__version__}, 1 thread; {load_average()}",
             "", f"`{Path(args.run).name}`: {before:,.0f} nodes per agent copied {args.copies}x, {after:,.0f} after "
             f"the blocks; {args.blocks} blocks of {args.steps} batches per side, in turn; same nodes and weights "
             f"at the end: {'yes' if same else 'NO'}.", "",
             "| side | ms per batch | this code's speed-up over it |", "|---|---:|---:|"]
    lines += [f"| {label} | {t:.1f} | {t / ms[0]:.2f}x |" for (label, _), t in zip(chosen, ms, strict=True)]
    emit("`python benchmarks/bench_large_team.py " + " ".join(sys.argv[1:]) + "`\n\n" + "\n".join(lines), args.out,
         "A large team's step with and without the patched readout, the grouped readout and the in-place row mask")


if __name__ == "__main__":
    main()
