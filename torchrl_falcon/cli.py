"""The ``torchrl-falcon`` command line.

* ``torchrl-falcon train [config=NAME|PATH] key=value ...`` runs an experiment: without
  ``config=``, the env's default (the minefield's best set, ``configs/minefield.toml``; see
  ``torchrl-falcon train --help`` for every option and named config);
* ``torchrl-falcon plot RUN [RUN ...]`` overlays the learning curves of run folders;
* ``torchrl-falcon compare RUN_A RUN_B`` compares two runs of the same seeds, seed by seed;
* ``torchrl-falcon diagnose RUN`` plays a finished run greedily and counts where its failures
  come from (:mod:`torchrl_falcon.trainers.diagnose`);
* ``torchrl-falcon sweep key=value ... --grid KEY=V1,V2 [--backend ray] out=DIR`` runs a grid of
  experiments (:mod:`torchrl_falcon.trainers.grid`);
* ``torchrl-falcon rollout`` plays masked random trials on the minefield and prints what
  happened to every vehicle: a quick check of an install.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from .envs.minefield import OUTCOMES, PRESETS, MinefieldEnv, rollout_gif


def _rollout(args: argparse.Namespace) -> int:
    kwargs = dict(num_agents=args.agents, max_steps=args.max_steps, reward_scheme=args.reward,
                  initial_heading=args.heading, move_order=args.move_order,
                  batch_size=[args.fields], seed=args.seed)
    if args.preset:
        kwargs["preset"] = args.preset
    else:
        kwargs.update(size=args.size, num_mines=args.mines)
    env = MinefieldEnv(**kwargs)
    start = time.perf_counter()
    td = env.reset()
    ret = torch.zeros(args.fields, args.agents)
    for _ in range(env.max_steps):
        td = env.step(env.rand_action(td))
        ret += td["next", "agents", "reward"][..., 0]
        if td["next", "done"].all():
            break
        td = td["next"]
    elapsed = time.perf_counter() - start
    final = td["next", "agents"]
    outcome, steps = final["outcome"][..., 0], final["steps"][..., 0]
    shortest = final["shortest_path"][..., 0]
    print(f"MinefieldEnv {env.size}x{env.size}, {env.num_mines} mines, {args.agents} vehicle(s), "
          f"{args.fields} field(s), random masked policy, seed {args.seed}")
    print(f"{'field':>5} {'vehicle':>7} {'outcome':>9} {'steps':>5} {'shortest':>8} {'return':>7}")
    for b in range(args.fields):
        for k in range(args.agents):
            print(f"{b:>5} {k:>7} {OUTCOMES[outcome[b, k]]:>9} {int(steps[b, k]):>5} "
                  f"{int(shortest[b, k]):>8} {float(ret[b, k]):>7.3f}")
    counts = torch.bincount(outcome.flatten(), minlength=len(OUTCOMES))
    total = outcome.numel()
    print("summary: " + ", ".join(f"{OUTCOMES[i]} {int(c)}/{total}" for i, c in enumerate(counts) if i))
    print(f"{elapsed * 1e3:.1f} ms for {total} vehicle trials")
    if args.gif:
        print("gif:", rollout_gif(MinefieldEnv(**kwargs), args.gif))
    return 0


def _options_help() -> str:
    import dataclasses

    from .trainers.config import ALIASES, DEFAULT_CONFIGS, LoggingConfig, TrainerConfig
    from .trainers.registry import ENVS, LEARNERS

    lines = ["options (key=value; a bare name works when it is unique):", "",
             "  config=NAME|PATH   a TOML experiment (named ones: " + ", ".join(_named_configs()) + "); without it",
             "                     the env's default: " + ", ".join(f"{e} -> {c}" for e, c in DEFAULT_CONFIGS.items())
             + " (the minefield's best set)",
             "  env=NAME           one of " + ", ".join(sorted(ENVS)),
             "  learner=NAME       one of " + ", ".join(sorted(LEARNERS)), ""]
    lines.append("  aliases: " + ", ".join(f"{k} -> {v}" for k, v in ALIASES.items()))
    sections = [("trainer", TrainerConfig), ("logging", LoggingConfig)]
    sections += [(f"env ({name})", entry.config) for name, entry in sorted(ENVS.items())]
    sections += [(f"learner ({name})", entry.config) for name, entry in sorted(LEARNERS.items())]
    for title, cls in sections:
        lines += ["", f"  {title}:"]
        fields = dataclasses.fields(cls)
        if title == "learner (td_falcon)":  # the set's own options, then the paper's, then the extensions
            from .modules.td_falcon_config import PAPER_OPTIONS, TDFalconConfig

            own = {f.name for f in fields} - {f.name for f in dataclasses.fields(TDFalconConfig)}
            readout = next(f.type for f in fields if f.name == "readout")
            groups = [("", "", [f for f in fields if f.name in own]),
                      ("the paper's options (None: the value of learner.params' set)", "",
                       [f for f in fields if f.name in PAPER_OPTIONS]),
                      ("extensions beyond the paper (None: the set's value; docs/deviations.md has those the "
                       "default set uses)", "",
                       [f for f in fields if f.name not in own and f.name not in PAPER_OPTIONS
                        and f.name != "readout"]),
                      ("the readout extensions, a section of their own (None: the set's value)", "readout.",
                       list(dataclasses.fields(readout)))]
        else:
            groups = [("", "", fields)]
        for heading, prefix, group in groups:
            if heading:
                lines.append(f"    {heading}:")
            for f in group:
                default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
                lines.append(f"    {'  ' if heading else ''}{title.split()[0]}.{prefix}{f.name}={default!r}")
    return "\n".join(lines)


def _named_configs() -> list[str]:
    from .trainers.config import CONFIG_DIR

    return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))


def _train(args: argparse.Namespace) -> int:
    from .trainers import ExperimentConfig, Trainer, apply_overrides
    from .trainers.config import experiment_config

    overrides = list(args.overrides)
    resume = [o for o in overrides if o.split("=", 1)[0] == "resume"]
    trials = None
    if resume:
        extra = [o for o in overrides if o.split("=", 1)[0] not in ("resume", "trials", "trainer.trials")]
        if extra:
            raise ValueError("resume= continues a run with its saved config; beside it give only trials=N (to "
                             f"extend the run to N trials), not {extra}")
        length = [o for o in overrides if o not in resume]
        if length:
            trials = apply_overrides(ExperimentConfig(), length).trainer.trials
        cfg = apply_overrides(ExperimentConfig(), resume)
    else:
        cfg = experiment_config(overrides)
        done = _finished_run(cfg)
        if done is not None:  # the same experiment, finished: nothing to run again
            print(f"{cfg.trainer.out} holds this experiment, finished; its summary (a new run needs another out=):")
            _print_summary(done, cfg.trainer.out)
            return 0
    summary = Trainer(cfg, trials=trials).train()
    _print_summary(summary, cfg.trainer.resume or cfg.trainer.out)
    return 0


def _finished_run(cfg):
    """The summary of ``cfg.trainer.out`` where it holds this experiment, finished; None where
    it holds nothing. A folder that holds another experiment, or this one unfinished, raises:
    a new run would overwrite its records."""
    import json

    from .trainers.checkpoints import has_checkpoint
    from .trainers.config import read_config
    from .trainers.sweep import finished_summary, same_experiment

    out = Path(cfg.trainer.out)
    if not (out / "config.json").exists() or not ((out / "metrics.csv").exists() or has_checkpoint(out)):
        return None
    try:
        saved = read_config(out / "config.json")
    except (ValueError, json.JSONDecodeError, OSError) as err:
        raise ValueError(f"out={cfg.trainer.out} holds a run whose config.json cannot be read ({err}); give "
                         f"another out= (or delete the folder) to start a new run there") from None
    same = same_experiment(saved, cfg, "progress")  # the bar is not part of the experiment
    summary = finished_summary(out, cfg.trainer.trials) if same else None
    if summary is not None:
        return summary
    if same or (has_checkpoint(out) and same_experiment(saved, cfg, "trials", "progress")):
        raise ValueError(f"out={cfg.trainer.out} holds this experiment, unfinished or of another length; continue "
                         f"it with `torchrl-falcon train resume={cfg.trainer.out} trials={cfg.trainer.trials}`, or "
                         f"give another out= to start anew")
    raise ValueError(f"out={cfg.trainer.out} holds another experiment's run; give another out= (or delete the "
                     f"folder) so that its records are not overwritten")


def _print_summary(summary: dict, folder) -> None:
    width = max(len(k) for k in summary)
    for key, value in summary.items():
        print(f"{key:<{width}}  {value:.4f}" if isinstance(value, float) else f"{key:<{width}}  {value}")
    print(f"run folder: {folder}")


def _plot(args: argparse.Namespace) -> int:
    from .trainers.plots import plot_runs

    labels = args.labels.split(",") if args.labels else None
    metrics = tuple(args.metrics.split(",")) if args.metrics else None
    print("wrote", plot_runs(args.runs, args.out, labels=labels, metrics=metrics, title=args.title))
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from .trainers.grid import parse_grid, run_grid
    from .trainers.metrics import headline_metric

    outs = [o for o in args.overrides if o.partition("=")[0].strip() in ("out", "trainer.out")]
    if len(outs) != 1:
        raise ValueError("sweep needs out=DIR once: the folder of the cells and of summary.csv")
    base = [o for o in args.overrides if o not in outs]
    out = outs[0].partition("=")[2].strip()
    grid = parse_grid(args.grid or [])
    rows = run_grid(base, grid, out, backend=args.backend, jobs=args.jobs, ray_address=args.ray_address)
    for row in rows:
        first = headline_metric(row, skip=grid)
        cell = ", ".join(f"{k}={row[k]}" for k in grid) or "cell"
        print(f"{cell}: {first} {row[first]:.4f}" if first else cell)
    print("wrote", Path(out) / "summary.csv")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from .trainers.compare import compare_runs

    text = compare_runs(args.run_a, args.run_b, args.metric, args.windows)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    print(text, end="")
    return 0


def _diagnose(args: argparse.Namespace) -> int:
    from .trainers.diagnose import diagnose

    text = diagnose(args.run, trials=args.trials, seed=args.seed).table()
    out = Path(args.out) if args.out else Path(args.run) / "diagnosis.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text, end="")
    print("wrote", out)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="torchrl-falcon", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    tr = sub.add_parser("train", help="run an experiment: key=value overrides over a named config",
                        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_options_help(),
                        description="example: torchrl-falcon train env=minefield learner=td_falcon agents=4 "
                                    "trials=3000 seeds=10 reward=immediate seed=0 out=runs/x\n"
                                    "resume:  torchrl-falcon train resume=runs/x [trials=N]  (continue bit-exactly; "
                                    "trials=N extends the run to N trials)")
    tr.add_argument("overrides", nargs="*", metavar="key=value")
    tr.set_defaults(func=_train)
    pl = sub.add_parser("plot", help="overlay the learning curves of run folders")
    pl.add_argument("runs", nargs="+", help="run folders (each with a metrics.csv)")
    pl.add_argument("--out", default="curves.png", help="PNG to write (default curves.png)")
    pl.add_argument("--labels", default=None, help="comma-separated legend labels, one per run")
    pl.add_argument("--metrics", default=None,
                    help="comma-separated metrics.csv columns (default success,normalized_steps,nodes, or "
                         "return,steps,nodes for runs without a success rate)")
    pl.add_argument("--title", default=None)
    pl.set_defaults(func=_plot)
    di = sub.add_parser("diagnose", help="greedy play of a finished run: where its failures come from",
                        description="Load a run folder's env and learner, play --trials greedy trials per field "
                                    "(no exploration, no learning) on fresh fields and count the outcomes, the "
                                    "tied and the never-learned moves, and what each failure saw.")
    di.add_argument("run", help="a run folder (with a checkpoint)")
    di.add_argument("--trials", type=int, default=100, help="greedy trials per field (default 100)")
    di.add_argument("--seed", type=int, default=0, help="seed of the fresh fields (default 0)")
    di.add_argument("--out", default=None, help="the markdown table (default RUN/diagnosis.md)")
    di.set_defaults(func=_diagnose)
    co = sub.add_parser("compare", help="two runs of the same seeds, compared seed by seed per window")
    co.add_argument("run_a", help="run folder A (with a checkpoint)")
    co.add_argument("run_b", help="run folder B, the same seeds")
    co.add_argument("--metric", default="success", help="a recorded metric (success, mine, nodes, ...)")
    co.add_argument("--windows", type=int, nargs="+", help="window ends (default: every window complete in both)")
    co.add_argument("--out", default=None, help="also write the markdown table here")
    co.set_defaults(func=_compare)
    sw = sub.add_parser("sweep", help="a grid of experiments, on this machine or on Ray",
                        description="Run every cell of the --grid value lists over the key=value overrides, "
                                    "each cell a full experiment in out=DIR/KEY=V,..., then DIR/summary.csv. "
                                    "Finished cells are reused, unfinished ones resumed.",
                        epilog="example: torchrl-falcon sweep trials=500 seeds=4 threads=1 --grid agents=1,4 "
                               "--grid reward=immediate,delayed --backend ray out=runs/grid")
    sw.add_argument("overrides", nargs="*", metavar="key=value", help="the base overrides, out=DIR among them")
    sw.add_argument("--grid", action="append", metavar="KEY=V1,V2", help="a key and its values (repeatable)")
    sw.add_argument("--backend", choices=("local", "ray"), default="local")
    sw.add_argument("--ray-address", default=None, help="a Ray cluster (default: RAY_ADDRESS, else a local Ray)")
    sw.add_argument("--jobs", type=int, default=1, help="local backend: processes (default 1)")
    sw.set_defaults(func=_sweep)
    ro = sub.add_parser("rollout", help="play random trials on the minefield and print per-vehicle outcomes")
    ro.add_argument("--agents", type=int, default=4, help="vehicles per field (default 4)")
    ro.add_argument("--fields", type=int, default=2, help="fields played at once (default 2)")
    ro.add_argument("--size", type=int, default=16, help="field side (default 16)")
    ro.add_argument("--mines", type=int, default=10, help="mines per field (default 10)")
    ro.add_argument("--preset", choices=sorted(PRESETS), default=None, help="one of the paper's fields")
    ro.add_argument("--max-steps", type=int, default=30, help="steps before a time-out (default 30)")
    ro.add_argument("--reward", choices=("immediate", "delayed"), default="immediate")
    ro.add_argument("--heading", choices=("random", "target"), default="random", help="initial heading")
    ro.add_argument("--move-order", choices=("simultaneous", "sequential"), default="simultaneous")
    ro.add_argument("--seed", type=int, default=0)
    ro.add_argument("--gif", default=None, help="also write field 0's trial to this GIF")
    ro.set_defaults(func=_rollout)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # sweep's key=value items may come after its options
        if getattr(args, "func", None) is not _sweep or any(e.startswith("-") for e in extra):
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.overrides += extra
    try:
        return args.func(args)
    except ValueError as err:
        print(f"torchrl-falcon: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: the trainer saved a checkpoint and said how to resume
        print("torchrl-falcon: interrupted", file=sys.stderr)
        return 130  # the shell's code for a SIGINT


if __name__ == "__main__":
    sys.exit(main())
