"""Greedy play of a finished run: where its failures come from.

``torchrl-falcon diagnose RUN [--trials 100] [--seed 0] [--out FILE]`` loads a run folder's
env and learner from its checkpoint, plays ``trials`` trials per field greedily (no
exploration, no learning) on fresh fields, and counts:

* every learner: the trials' metrics (success, mine, collision, ... or return and steps),
  per seed and over the seeds; the agent-steps where the greedy move was tied with another
  allowed move on Q (ties are broken at random), and where every allowed move was tied (and
  at Q = 0: nothing learned tells the moves apart);
* the project's envs: the share of the greedy moves that took each action (a team stuck on
  one move shows here);
* TD-FALCON on the project's envs: the moves whose Q was read from the uncommitted node
  (no node of that move had resonated with the state: a move never learned there);
* the minefield: per mine hit, whether the sonar showed the mine on the chosen ray and a
  safe allowed move existed; per collision, whether the vehicle sonar showed a vehicle on
  the chosen ray; per time-out, how far from the target the vehicle stopped;
* pursuit: per failed trial, how many of the prey's 8 neighbour cells the predators held.

Examples:
    >>> import tempfile
    >>> from torchrl_falcon.trainers.sweep import run_one
    >>> out = tempfile.mkdtemp()
    >>> _ = run_one(["learner.params=lab", "agents=2", "trials=2", "seeds=2", "window=1", "progress=false",
    ...              "logging.figures=false", f"out={out}"], verbose=False)
    >>> d = diagnose(out, trials=3)
    >>> d.trials, sorted(d.metrics)[:3], d.counts["trials"]
    (3, ['collision', 'mine', 'normalized_steps'], 6)
    >>> "| success |" in d.table()
    True
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from ..envs import minefield, pursuit
from .metrics import RATES, TrialRecorder


@dataclass
class Diagnosis:
    """What :func:`diagnose` counted: ``metrics`` maps each trial metric to its mean per seed
    ``[seeds]`` over the greedy trials; ``counts`` holds the agent-step and trial counts, each
    key ``"what: detail"`` a subset of ``"what"``."""

    run: str
    env: str
    learner: str
    trials: int
    seed: int
    metrics: dict[str, torch.Tensor] = field(default_factory=dict)
    counts: Counter = field(default_factory=Counter)

    def table(self) -> str:
        """The diagnosis as markdown: the metrics per seed, then the counts with each detail's
        share of what it details."""
        seeds = next(iter(self.metrics.values())).numel() if self.metrics else 0
        fmt = lambda name, v: "–" if v != v else f"{100 * v:.1f}%" if name in RATES else f"{v:.2f}"  # noqa: E731
        lines = [f"# Greedy play of `{self.run}`", "",
                 f"{self.env}, {self.learner}; {self.trials} greedy trials per field on fresh fields "
                 f"(seed {self.seed}), no exploration, no learning.", "",
                 "| metric | mean over runs | " + " | ".join(f"run {i}" for i in range(seeds)) + " |",
                 "|---|---:|" + "---:|" * seeds]
        for name, per_seed in self.metrics.items():
            mean = float(per_seed[~per_seed.isnan()].mean()) if bool((~per_seed.isnan()).any()) else float("nan")
            lines.append(f"| {name} | {fmt(name, mean)} | " + " | ".join(fmt(name, float(v)) for v in per_seed) + " |")
        lines += ["", "| count | value | share |", "|---|---:|---:|"]
        for key, value in self.counts.items():
            base = self.counts.get(key.rsplit(": ", 1)[0]) if ": " in key else None
            share = f"{value / base:.1%}" if base else ""
            lines.append(f"| {key} | {value:,} | {share} |")
        return "\n".join(lines) + "\n"


def diagnose(run: str | Path, trials: int = 100, seed: int = 0) -> Diagnosis:
    """Greedy play of run folder ``run`` (see the module docstring): ``trials`` trials per
    field, on fields drawn from ``seed``. Raises ``ValueError`` for a folder without a
    checkpoint, or for ``trials`` below 1."""
    from .registry import ENVS
    from .trial_loop import Trainer

    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials={trials!r} must be an int >= 1")
    trainer = Trainer.from_run(run)
    cfg, env, policy = trainer.cfg, trainer.env, trainer.learner.policy
    entry = ENVS[cfg.env]
    n = env.batch_size[0]
    key = env.action_keys[0]
    level = key[:-1] if isinstance(key, tuple) else ()  # the group that holds the action, or the root
    recorder = TrialRecorder(n, trials, trials, entry.summarize, entry.group)
    counts: Counter = Counter()
    probe = _EnvProbe.of(env, counts)
    names = probe.action_names if probe else ()
    env.set_seed(seed)
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        while int(recorder.completed().min()) < trials:
            live = (recorder.counts < trials)[:, None]  # [B, 1]: fields still playing counted trials
            td = policy(td)
            agents = td.get(level) if level else td
            action = _action_index(agents)
            active = _active(agents, live, action)
            tie = _count_choices(counts, agents, action, active)
            for a, name in enumerate(names):
                counts[f"agent-steps: the greedy move was {name}"] += int((active & (action == a)).sum())
            _count_fresh(counts, policy, agents, action, active)
            before = probe.before(td, action, tie) if probe else None
            td = env.step(td)
            nxt = td.get("next")
            if probe:
                probe.after(nxt, active, before, live[:, 0])
            recorder.record(nxt)
            td = env.maybe_reset(step_mdp(td))
    metrics = {name: store[:, :trials].nanmean(-1) for name, store in recorder.records.items()}
    counts["trials"] = trials * n
    counts = Counter(dict(sorted(counts.items(), key=lambda kv: _order(kv[0]))))  # stable: details keep their order
    return Diagnosis(str(run), cfg.env, cfg.learner, trials, seed, metrics, counts)


def _order(key: str) -> int:
    top = key.split(": ")[0]
    first = ("trials", "agent-steps", "mine hits", "collisions", "time-outs", "failed trials")
    return first.index(top) if top in first else len(first)


def _active(agents: TensorDictBase, live: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``[B, K]``: the agents that act this step (every agent where the env emits no
    ``mask``) in fields still playing counted trials."""
    mask = agents.get("mask", None)
    if mask is None:
        return live.expand(action.shape)
    return mask.reshape(action.shape) & live


def _action_index(agents: TensorDictBase) -> torch.Tensor:
    """``[B, K]`` action indices, from a categorical or a one-hot action."""
    action = agents.get("action")
    value = agents.get("action_value", None)
    if value is not None and action.shape == value.shape:  # one-hot
        action = action.argmax(-1)
    return action.reshape(action.shape[0], -1)


def _count_choices(counts: Counter, agents: TensorDictBase, action: torch.Tensor,
                   active: torch.Tensor) -> torch.Tensor | None:
    """Agent-steps, and the greedy moves tied on Q with another allowed move; returns those
    ``[B, K]``, or None for a learner that reads no values."""
    counts["agent-steps"] += int(active.sum())
    q = agents.get("action_value", None)
    if q is None:  # e.g. the random learner: no values to read
        return None
    q = q.reshape(*active.shape, -1)
    mask = agents.get("action_mask", None)
    mask = torch.ones_like(q, dtype=torch.bool) if mask is None else mask.reshape(q.shape)
    qm = q.masked_fill(~mask, float("-inf"))
    top = qm.gather(-1, action[..., None])[..., 0]
    tied = ((qm == top[..., None]) & mask).sum(-1)
    counts["agent-steps: the greedy move tied on Q with another allowed move"] += int((active & (tied > 1)).sum())
    every = active & (tied == mask.sum(-1)) & (tied > 1)
    counts["agent-steps: every allowed move tied on Q"] += int(every.sum())
    counts["agent-steps: every allowed move tied on Q: at Q = 0"] += int((every & (top == 0)).sum())
    return tied > 1


def _count_fresh(counts: Counter, policy, agents: TensorDictBase, action: torch.Tensor, active: torch.Tensor) -> None:
    """TD-FALCON on its own envs: the moves whose Q came from the uncommitted node."""
    net = getattr(policy, "net", None)
    if net is None or getattr(policy, "adapter", None) is not None or "observation" not in agents.keys():
        return
    obs = agents.get("observation")
    _, winners = policy.q_values(obs.reshape(-1, obs.shape[-1]), winners=True)
    if winners.shape[0] != active.numel():  # a network shared by a team: not one per agent
        return
    fresh = winners >= net.num_committed[:, None]
    chosen = fresh.gather(-1, action.reshape(-1, 1))[:, 0].reshape(active.shape)
    counts["agent-steps: the greedy move's Q read from the uncommitted node (never learned there)"] += \
        int((active & chosen).sum())


class _EnvProbe:
    """What the project's envs can say about a failure, read between ``step`` and its reset."""

    def __init__(self, env, counts: Counter):
        self.env, self.counts = env, counts

    @staticmethod
    def of(env, counts: Counter):
        base = getattr(env, "base_env", env)
        if isinstance(base, minefield.MinefieldEnv):
            return _MinefieldProbe(base, counts)
        if isinstance(base, pursuit.PursuitEnv):
            return _PursuitProbe(base, counts)
        return None


class _MinefieldProbe(_EnvProbe):
    action_names = tuple(f"{45 * t:+d}°" if t else "0°" for t in minefield.TURNS)  # each action's heading change

    def before(self, td, action, tie):
        agents = td.get("agents")
        sonar = agents.get("mine_sonar")  # [B, K, 5]: 1 / distance to the nearest mine on each ray (1: next cell)
        safe = (agents.get("action_mask") & (sonar < 1.0)).any(-1)
        cars = agents.get("vehicle_sonar").gather(-1, action[..., None])[..., 0] > 0
        return dict(safe=safe, cars=cars, tie=tie)

    def after(self, nxt, active, before, live):
        COLLISION, MINE, TIMEOUT = minefield.COLLISION, minefield.MINE, minefield.TIMEOUT
        c = self.counts
        outcome = nxt.get(("agents", "outcome"))[..., 0]
        hit = (outcome == MINE) & active
        c["mine hits"] += int(hit.sum())
        c["mine hits: a safe allowed move existed (no mine on its ray's next cell)"] += int((hit & before["safe"]).sum())
        if before["tie"] is not None:
            c["mine hits: the move tied on Q with another allowed move"] += int((hit & before["tie"]).sum())
        crash = (outcome == COLLISION) & active
        c["collisions"] += int(crash.sum())  # of the vehicles that moved
        c["collisions: the vehicle sonar showed a vehicle on the chosen ray"] += int((crash & before["cars"]).sum())
        if before["tie"] is not None:
            c["collisions: the move tied on Q with another allowed move"] += int((crash & before["tie"]).sum())
        late = (outcome == TIMEOUT) & (nxt.get("done")[..., 0] & live)[:, None]
        dist = self.env.target_distance()
        c["time-outs"] += int(late.sum())
        c["time-outs: stopped next to the target"] += int((late & (dist == 1)).sum())
        c["time-outs: stopped 2 cells away"] += int((late & (dist == 2)).sum())
        c["time-outs: stopped farther"] += int((late & (dist > 2)).sum())


class _PursuitProbe(_EnvProbe):
    action_names = ("N", "NE", "E", "SE", "S", "SW", "W", "NW", "stay")  # prey.MOVES, then staying

    def before(self, td, action, tie):
        return None

    def after(self, nxt, active, before, live):
        COLLISION, ESCAPE, SUCCESS, TIMEOUT = pursuit.COLLISION, pursuit.ESCAPE, pursuit.SUCCESS, pursuit.TIMEOUT
        c = self.counts
        done = nxt.get("done")[..., 0] & live
        outcome = nxt.get("outcome")[..., 0]
        held = self.env.ring_held()
        failed = done & (outcome != SUCCESS)
        c["failed trials"] += int(failed.sum())
        for code, name in ((COLLISION, "collision"), (ESCAPE, "escape"), (TIMEOUT, "time-out")):
            c[f"failed trials: {name}"] += int((failed & (outcome == code)).sum())
        need = self.env.capture_neighbours
        c[f"failed trials: the predators held {need - 1} of the {need} cells a capture needs"] += \
            int((failed & (held == need - 1)).sum())
        c["failed trials: the predators held at most half of those cells"] += int((failed & (2 * held <= need)).sum())
