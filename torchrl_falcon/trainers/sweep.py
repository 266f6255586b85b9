"""Run many experiments, in parallel processes, resuming or reusing what is already on disk.

A run is a list of ``key=value`` overrides (``config=NAME`` first if any), exactly what
``torchrl-falcon train`` takes. A run whose folder holds a ``summary.json`` made with the
same config is reused; one whose folder holds a checkpoint of the same config is resumed
bit-exactly, and one of the same config but fewer trials is extended to the new number
(the same numbers as a straight run of that length); anything else starts afresh. So a
sweep interrupted half-way costs only the trials it had not checkpointed.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import multiprocessing as mp
import os
import time
from collections.abc import Sequence
from pathlib import Path

from .checkpoints import has_checkpoint
from .config import ExperimentConfig, experiment_config, load_config, read_config
from .metrics import headline_metric


def config_of(items: Sequence[str]) -> ExperimentConfig:
    """The experiment that ``torchrl-falcon train *items`` would run."""
    return experiment_config(list(items))


def same_experiment(saved: ExperimentConfig, cfg: ExperimentConfig, *ignore: str) -> bool:
    """Whether ``saved`` (a run folder's config) is ``cfg``'s experiment, the trainer settings
    named in ``ignore`` (e.g. ``"trials"``) aside."""
    trainer = dataclasses.replace(saved.trainer, **{k: getattr(cfg.trainer, k) for k in ignore})
    return dataclasses.replace(saved, trainer=trainer) == cfg


def finished_summary(out: Path, trials: int) -> dict | None:
    """The ``summary.json`` of run folder ``out`` where it finished ``trials`` trials, else None."""
    if not (out / "summary.json").exists():
        return None
    summary = json.loads((out / "summary.json").read_text())
    # a summary of fewer trials is stale: an extension to more trials was interrupted before
    # the trainer removed it at its start (folders written before it did)
    return summary if summary.get("trials") == trials else None


def run_one(items: Sequence[str], verbose: bool = True) -> dict:
    """Run (or reuse, or resume) one experiment and return its summary."""
    from .trial_loop import Trainer

    cfg = config_of(items)
    out = Path(cfg.trainer.out)
    saved = read_config(out / "config.json") if (out / "config.json").exists() else None
    if saved is not None and same_experiment(saved, cfg):
        summary = finished_summary(out, cfg.trainer.trials)
        if summary is not None:
            return summary
    trials = None
    if saved is not None and has_checkpoint(out) and same_experiment(saved, cfg, "trials"):
        # the same experiment, perhaps of another length: resume it to cfg's trials
        cfg.trainer.resume = str(out)
        trials = cfg.trainer.trials
    start = time.time()
    summary = Trainer(cfg, trials=trials).train()
    if verbose:
        first = headline_metric(summary)
        print(f"done {out}: {first} {summary[first]:.3f} in {time.time() - start:.0f} s", flush=True)
    return summary


def _run_quietly(items: list[str]) -> dict:
    """A cell as a Ray task runs it: :func:`run_one` without its progress line."""
    return run_one(items, verbose=False)


def run_on_ray(runs: list[list[str]], address: str | None) -> list[dict]:
    """Summaries of ``runs``, each run as a Ray task asking for its ``trainer.threads`` CPUs (at
    least 1), on the cluster at ``address`` (or ``RAY_ADDRESS``), else on a local Ray started
    and shut down here."""
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs the 'ray' package: pip install 'torchrl-falcon[ray]'") from None
    address = address or os.environ.get("RAY_ADDRESS")
    started = not ray.is_initialized()
    if started:
        if address is None:  # a local Ray: its workers at normal priority (Ray's 15 lets any other job starve them)
            os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        tasks = []
        for items in runs:
            threads = config_of(items).trainer.threads
            task = ray.remote(num_cpus=max(1, threads))(_run_quietly)
            tasks.append(task.remote(items))
        return ray.get(tasks)
    finally:
        if started:
            ray.shutdown()


def run_many(runs: Sequence[Sequence[str]], jobs: int = 1, verbose: bool = True, backend: str = "local",
             ray_address: str | None = None) -> list[dict]:
    """Summaries of ``runs``, in order; ``jobs > 1`` spreads them over spawned processes, and
    ``backend="ray"`` makes each a Ray task (:mod:`~torchrl_falcon.trainers.grid` says how),
    on the cluster at ``ray_address`` or a local Ray.

    Examples:
        >>> import tempfile
        >>> out = tempfile.mkdtemp()
        >>> runs = [["learner=random", "trials=2", "seeds=2", "window=1", "progress=false",
        ...          "logging.figures=false", f"out={out}/{k}"] for k in ("a", "b")]
        >>> [s["trials"] for s in run_many(runs, verbose=False)]
        [2, 2]
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs={jobs!r} must be an int >= 1")
    if backend not in ("local", "ray"):
        raise ValueError(f"backend={backend!r} is not valid; expected 'local' or 'ray'")
    for items in runs:  # fail on a bad config before anything starts
        config_of(items)
    if backend == "ray":
        return run_on_ray([list(r) for r in runs], ray_address)
    if jobs == 1 or len(runs) == 1:
        return [run_one(items, verbose) for items in runs]
    with mp.get_context("spawn").Pool(min(jobs, len(runs))) as pool:
        return pool.map(functools.partial(run_one, verbose=verbose), [list(r) for r in runs], chunksize=1)


def add_backend_arguments(parser) -> None:
    """``--backend local|ray`` and ``--ray-address`` on an example script's ``argparse`` parser, for
    :func:`run_many`."""
    parser.add_argument("--backend", choices=("local", "ray"), default="local",
                        help="local: processes here (--jobs); ray: each run a Ray task")
    parser.add_argument("--ray-address", default=None, help="a Ray cluster (default: RAY_ADDRESS, else a local Ray)")


def summary_on_disk(run: str | Path) -> dict:
    """The summary of the run folder ``run``: its ``summary.json`` when it finished, else its
    last metrics window with ``partial`` (the trial it reached) and ``wall_time_s`` added.

    Examples:
        >>> import tempfile
        >>> out = tempfile.mkdtemp()
        >>> _ = run_one(["learner=random", "trials=2", "seeds=2", "window=1", "progress=false",
        ...              "logging.figures=false", f"out={out}/a"], verbose=False)
        >>> summary_on_disk(f"{out}/a")["trials"]
        2
    """
    from .plots import read_metrics

    run = Path(run)
    summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() else None
    if not (run / "metrics.csv").exists():
        if summary is None:
            raise FileNotFoundError(f"{run} holds neither summary.json nor metrics.csv")
        return summary
    last = {k: v[-1] for k, v in read_metrics(run).items()}
    # a summary of fewer trials than the metrics reach is stale: an older trainer left it
    # behind when an extension of the run was interrupted
    if summary is not None and summary.get("trials", 0) >= last["trial"]:
        return summary
    return dict(last, wall_time_s=last["wall_time"], partial=int(last["trial"]))


def cells_on_disk(cells: Sequence, runs: Sequence[str | Path]) -> tuple[list, list[dict]]:
    """Of ``cells`` (any labels) and their run folders ``runs``, the cells that have results
    on disk (a ``summary.json`` or a ``metrics.csv``) and their :func:`summary_on_disk`.

    Examples:
        >>> import tempfile
        >>> out = tempfile.mkdtemp()
        >>> _ = run_one(["learner=random", "trials=2", "seeds=2", "window=1", "progress=false",
        ...              "logging.figures=false", f"out={out}/a"], verbose=False)
        >>> cells, summaries = cells_on_disk(["a", "b"], [f"{out}/a", f"{out}/b"])
        >>> cells, summaries[0]["trials"]
        (['a'], 2)
    """
    kept = [(cell, Path(run)) for cell, run in zip(cells, runs, strict=True)
            if (Path(run) / "summary.json").exists() or (Path(run) / "metrics.csv").exists()]
    return [cell for cell, _ in kept], [summary_on_disk(run) for _, run in kept]


#: the named minefield sets of the example scripts -> their config (``configs/NAME.toml``); each
#: is the one before plus a switch (docs/deviations.md). ``best`` is the default experiment,
#: ``minefield``: ``rays_near`` with the plain TD update.
MINEFIELD_VARIANTS: dict[str, str] = {
    "lab_turns": "minefield_lab_turns", "vigilant_turns": "minefield_vigilant_turns",
    "lab_turns_facing": "minefield_lab_turns_facing", "rays_mean": "minefield_rays_mean",
    "rays_keep": "minefield_rays_keep", "rays_range": "minefield_rays_range", "rays_near": "minefield_rays_near",
    "best": "minefield",
}


def _text(value) -> str:
    """An option's value as an override writes it (``true``/``false`` for a bool)."""
    return str(value).lower() if isinstance(value, bool) else str(value)


def _departures(name: str) -> list[str]:
    """The overrides that turn the paper's config (``minefield_immediate``) into named config
    ``name``, the reward scheme and the team size aside."""
    paper, named = load_config("minefield_immediate"), load_config(name)
    out = [f"learner.params={named.learner_options.params}"]
    for section, skip in (("env", ("reward_scheme", "num_agents")), ("learner", ("params",))):
        out += _changed(section, getattr(paper, f"{section}_options"), getattr(named, f"{section}_options"), skip)
    return out


def _changed(prefix: str, a, b, skip=()) -> list[str]:
    """``prefix.field=value`` for each field of options ``b`` that differs from ``a``; a nested
    section (``learner.readout``) field by field."""
    out = []
    for f in dataclasses.fields(b):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if f.name in skip or va == vb:
            continue
        out += _changed(f"{prefix}.{f.name}", va, vb) if dataclasses.is_dataclass(vb) else \
            [f"{prefix}.{f.name}={_text(vb)}"]
    return out


def minefield_params(params: str, reward: str) -> list[str]:
    """The overrides of a minefield parameter set (or :data:`MINEFIELD_VARIANTS` name) on
    ``config=minefield_<reward>``. A set's delayed-reward form is the learner's own
    (:data:`~torchrl_falcon.modules.td_falcon_config.DELAYED_REWARD`).

    Examples:
        >>> minefield_params("lab_turns_facing", "delayed")
        ['learner.params=lab', 'env.initial_heading=target', 'env.move_order=turns']
        >>> minefield_params("best", "immediate")  # doctest: +NORMALIZE_WHITESPACE
        ['learner.params=best', 'env.initial_heading=target', 'env.move_order=turns', 'env.target_range=true',
         'env.target_range_cap=2']
        >>> minefield_params("paper", "immediate")
        ['learner.params=paper']
    """
    if reward not in ("immediate", "delayed"):
        raise ValueError(f"reward={reward!r} is not valid; expected 'immediate' or 'delayed'")
    return _departures(MINEFIELD_VARIANTS[params]) if params in MINEFIELD_VARIANTS else [f"learner.params={params}"]
