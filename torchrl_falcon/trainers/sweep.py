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
import time
from collections.abc import Sequence
from pathlib import Path

from .config import ExperimentConfig, experiment_config, load_config, read_config


def config_of(items: Sequence[str]) -> ExperimentConfig:
    """The experiment that ``torchrl-falcon train *items`` would run."""
    return experiment_config(list(items))


def run_one(items: Sequence[str], verbose: bool = True) -> dict:
    """Run (or reuse, or resume) one experiment and return its summary."""
    from .trial_loop import Trainer

    cfg = config_of(items)
    out = Path(cfg.trainer.out)
    saved = read_config(out / "config.json") if (out / "config.json").exists() else None
    same = saved == cfg
    if same and (out / "summary.json").exists():
        summary = json.loads((out / "summary.json").read_text())
        # a summary of fewer trials is stale: an extension to cfg's trials was interrupted
        # before the trainer removed it at its start (folders written before it did)
        if summary.get("trials") == cfg.trainer.trials:
            return summary
    trials = None
    if saved is not None and (out / "checkpoint").exists() and (
            dataclasses.replace(saved, trainer=dataclasses.replace(saved.trainer, trials=cfg.trainer.trials)) == cfg):
        # the same experiment, perhaps of another length: resume it to cfg's trials
        cfg.trainer.resume = str(out)
        trials = cfg.trainer.trials
    start = time.time()
    summary = Trainer(cfg, trials=trials).train()
    if verbose:
        print(f"done {out}: success {summary['success']:.3f} in {time.time() - start:.0f} s", flush=True)
    return summary


def run_many(runs: Sequence[Sequence[str]], jobs: int = 1, verbose: bool = True) -> list[dict]:
    """Summaries of ``runs``, in order; ``jobs > 1`` spreads them over spawned processes.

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
    for items in runs:  # fail on a bad config before anything starts
        config_of(items)
    if jobs == 1 or len(runs) == 1:
        return [run_one(items, verbose) for items in runs]
    with mp.get_context("spawn").Pool(min(jobs, len(runs))) as pool:
        return pool.map(functools.partial(run_one, verbose=verbose), [list(r) for r in runs], chunksize=1)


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


#: named minefield parameter sets of the example scripts: a learner parameter set plus env
#: and learner switches. Any other name is a plain ``learner.params`` set. ``rays_mean`` is
#: ``lab_turns_facing`` with a vigilance of its own for each sonar ray and for the bearing,
#: readouts from nodes of the move (falling back to the move's ordinary winner where no node
#: passes the parts), initial Q 0, and each node's Q the sample mean of its targets
#: (docs/results/minefield.md). ``rays_keep`` is ``rays_mean`` whose fallback still tests
#: the mine and vehicle sonar ray that each move takes (``learner.readout_fallback_keep``);
#: ``rays_range`` adds the target range to the state (``env.target_range=true``), with a part
#: of its own (ρ 0.9), so that a vehicle next to the target is in a state of its own.
#: ``rays_near`` caps that range at 2 (``env.target_range_cap=2``): it tells only whether a
#: vehicle is next to the target, so the states farther away are not split by distance.
MINEFIELD_VARIANTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "lab_turns": ("lab", ("env.move_order=turns",)),
    "vigilant_turns": ("vigilant", ("env.move_order=turns",)),
    "lab_turns_facing": ("lab", ("env.move_order=turns", "env.initial_heading=target")),
    "rays_mean": ("lab", ("env.move_order=turns", "env.initial_heading=target",
                          "learner.part_vigilance=mine_sonar[*]:0.6,vehicle_sonar[*]:0.6,target_bearing:1.0",
                          "learner.readout_action_vigilance=true", "learner.readout_part_fallback=true",
                          "learner.initial_q=0.0", "learner.td_learning_schedule=visits",
                          "learner.value_learning=replace", "learner.td_learning_rate=0.05")),
}
MINEFIELD_VARIANTS["rays_keep"] = ("lab", MINEFIELD_VARIANTS["rays_mean"][1]
                                   + ("learner.readout_fallback_keep=mine_sonar[@],vehicle_sonar[@]",))
MINEFIELD_VARIANTS["rays_range"] = ("lab", tuple(
    o + ",target_range:0.9" if o.startswith("learner.part_vigilance=") else o for o in MINEFIELD_VARIANTS["rays_keep"][1])
    + ("env.target_range=true",))

def _env_departures(name: str) -> tuple[str, ...]:
    """The env options of named config ``name`` that differ from the paper's (``minefield_immediate``)."""
    paper, named = load_config("minefield_immediate").env_options, load_config(name).env_options
    return tuple(f"env.{f.name}={str(getattr(named, f.name)).lower()}" for f in dataclasses.fields(named)
                 if f.name not in ("reward_scheme", "num_agents") and getattr(named, f.name) != getattr(paper, f.name))


#: the best set: the named config ``minefield`` (TD-FALCON's ``best`` set and its env options)
MINEFIELD_VARIANTS["rays_near"] = ("best", _env_departures("minefield"))
#: extra overrides of a variant under immediate reward (the lab code's ``Q = r`` as a sample
#: mean: the TD target with γ = 0).
MINEFIELD_IMMEDIATE: dict[str, tuple[str, ...]] = dict.fromkeys(
    ("rays_mean", "rays_keep", "rays_range"), ("learner.reward_as_target=false", "learner.td_discount=0.0"))


def minefield_params(params: str, reward: str) -> list[str]:
    """The overrides of a minefield parameter set (or :data:`MINEFIELD_VARIANTS` name) under ``reward``.

    The lab code learns ``Q = r`` under immediate reward but uses the TD target with γ 0.9
    under delayed reward; the learner applies that itself on a delayed-reward env
    (:data:`~torchrl_falcon.modules.td_falcon_config.DELAYED_REWARD`).

    Examples:
        >>> minefield_params("lab_turns_facing", "delayed")
        ['learner.params=lab', 'env.move_order=turns', 'env.initial_heading=target']
        >>> minefield_params("rays_near", "delayed")  # doctest: +NORMALIZE_WHITESPACE
        ['learner.params=best', 'env.initial_heading=target', 'env.move_order=turns', 'env.target_range=true',
         'env.target_range_cap=2']
        >>> minefield_params("paper", "immediate")
        ['learner.params=paper']
        >>> minefield_params("rays_mean", "immediate")[-2:]  # Q = r as a sample mean
        ['learner.reward_as_target=false', 'learner.td_discount=0.0']
    """
    if reward not in ("immediate", "delayed"):
        raise ValueError(f"reward={reward!r} is not valid; expected 'immediate' or 'delayed'")
    base, env = MINEFIELD_VARIANTS.get(params, (params, ()))
    out = [f"learner.params={base}", *env]
    if reward == "immediate":
        out += list(MINEFIELD_IMMEDIATE.get(params, ()))
    return out
