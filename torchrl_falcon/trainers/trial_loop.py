"""The trial loop: a TorchRL ``Collector`` feeding any registered learner.

Parallel runs (seeds) are the env's batch dimension: ``trainer.seeds=10`` is one env of
10 fields, with one set of networks per field, and every run records its own trials.
The loop knows only the :class:`~torchrl_falcon.trainers.learner.Learner` interface.

Seeding: ``torch.manual_seed(seed)``; the env's generator gets ``seed`` and the
learner's ``seed + 1``. A run folder holds ``config.json``, ``metrics.csv`` (one row per
window, mean and std over runs), TorchRL logger output (``logs/`` CSV,
``tensorboard/``), ``checkpoint/`` (a ``torchrl.checkpoint.Checkpoint``), ``summary.json``
and ``curves.png``. A finished run extended with ``resume=RUN trials=N`` keeps its earlier
summary as ``summary_<trials>.json``.
"""
from __future__ import annotations

import csv
import dataclasses
import errno
import json
import math
import signal
import time
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.checkpoint import Checkpoint, GlobalRNGState
from torchrl.collectors import Collector

from .checkpoints import has_checkpoint, intact_checkpoint, save_checkpoint
from .config import ExperimentConfig, read_config, save_config
from .metrics import TrialRecorder, headline_metric
from .registry import ENVS, LEARNERS

class StepHandoff:
    """Where the loop's ``Collector`` writes each step: the collector's direct-write path
    (``replay_buffer`` with ``extend_buffer=False``) calls :meth:`add` once per env step and
    yields nothing, so a one-step batch is handed over as the step's own tensordict ``[B]``,
    neither stacked into ``[B, 1]`` nor copied; the loop consumes it before the next step is
    collected. A learner of ``steps_per_batch > 1`` gets its steps stacked, ``[B, T]``."""

    def __init__(self):
        self._steps: list[TensorDictBase] = []

    def add(self, tensordict: TensorDictBase) -> None:
        self._steps.append(tensordict)

    def pop(self) -> TensorDictBase:
        steps, self._steps = self._steps, []
        if not steps:
            raise RuntimeError("the collector yielded without writing a step")
        return steps[0] if len(steps) == 1 else torch.stack(steps, -1)


def step_collector(env, policy, frames_per_batch: int) -> tuple[Collector, StepHandoff]:
    """The loop's ``Collector`` over ``env`` and ``policy`` and the hand-off it writes each step
    to: iterate the collector, then :meth:`StepHandoff.pop` the step. No learner reads
    ``("collector", "traj_ids")``, so none are kept.

    Examples:
        >>> from torchrl_falcon.envs import MinefieldEnv
        >>> from torchrl_falcon.trainers.learner import RandomConfig, RandomLearner
        >>> env = MinefieldEnv(num_agents=2, batch_size=[3], seed=0)
        >>> collector, handoff = step_collector(env, RandomLearner(env, RandomConfig(), 0).policy, 3)
        >>> _ = next(iter(collector))
        >>> handoff.pop().batch_size
        torch.Size([3])
        >>> collector.shutdown()
    """
    handoff = StepHandoff()
    # On the env's device the carrier keeps it, so the env's step_and_maybe_reset does not copy it
    # over each step (`tensordict.to(env.device)` of a carrier without one).
    on_device = {} if env.device is None else dict(device=env.device, trust_policy=True)
    collector = Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=-1,
                          auto_register_policy_transforms=False, track_traj_ids=False, replay_buffer=handoff,
                          extend_buffer=False, **on_device)
    # A collector that stacks its batches calls the policy once on its first observation while it
    # builds them, to learn the policy's output keys; this one reads them from `out_keys` instead.
    # The same call here keeps every exploration draw where the stacking collector had it, so a
    # seed's run is the same, step for step.
    with torch.no_grad():
        policy(collector._carrier.copy())
    return collector, handoff


class _Progress:
    """Counters that survive a resume: agent-steps taken and wall time."""

    def __init__(self):
        self.agent_steps, self.wall = 0, 0.0

    def state_dict(self) -> dict:
        return {"agent_steps": self.agent_steps, "wall": self.wall}

    def load_state_dict(self, state: dict) -> None:
        self.agent_steps, self.wall = int(state["agent_steps"]), float(state["wall"])


class Trainer:
    """Run one experiment (or resume one) and write its run folder.

    Args:
        cfg: the experiment; with ``cfg.trainer.resume`` set, the saved config of that
            folder is used instead and the run continues where its checkpoint left it.
        callbacks: callables ``(trainer, rows)`` called after each batch with the
            windows completed in it (e.g. to stop early or to test interruption).
        trials: with ``cfg.trainer.resume`` only: continue to this many trials instead of
            the saved number, e.g. to extend a finished 3000-trial run to 5000 (its
            ``config.json`` is updated). The extended run equals a straight run of that
            length. It must not be below the trials the run has already completed.

    Examples:
        >>> import tempfile
        >>> from torchrl_falcon.trainers.config import apply_overrides, ExperimentConfig
        >>> cfg = apply_overrides(ExperimentConfig(), ["learner=random", "agents=2", "trials=4",
        ...     "seeds=2", "window=2", "progress=false", f"out={tempfile.mkdtemp()}"])
        >>> summary = Trainer(cfg).train()
        >>> summary["trials"], 0.0 <= summary["success"] <= 1.0
        (4, True)
    """

    def __init__(self, cfg: ExperimentConfig, callbacks=(), trials: int | None = None):
        if trials is not None and (isinstance(trials, bool) or not isinstance(trials, int) or trials < 1):
            raise ValueError(f"trials={trials!r} must be None or an int >= 1")
        self._extend = False
        if cfg.trainer.resume:
            folder = Path(cfg.trainer.resume)
            if not (folder / "config.json").exists() or not has_checkpoint(folder):
                raise ValueError(f"resume={cfg.trainer.resume!r} holds no config.json and checkpoint/ to resume from")
            cfg = read_config(folder / "config.json")
            cfg.trainer.out, cfg.trainer.resume = str(folder), str(folder)
            if trials is not None and trials != cfg.trainer.trials:
                cfg.trainer.trials, self._extend = trials, True
        elif trials is not None:
            raise ValueError(f"trials={trials} extends a resumed run, but cfg.trainer.resume is not set; "
                             "set cfg.trainer.trials for a new run")
        if cfg.trainer.trials < cfg.trainer.window:
            raise ValueError(f"trainer.trials={cfg.trainer.trials} is below trainer.window={cfg.trainer.window}: the "
                             f"metrics and the summary are per window of trials, so a run needs at least one "
                             f"(lower window)")
        self.cfg, self.callbacks = cfg, list(callbacks)
        self.out = Path(cfg.trainer.out)
        self._stop = False

    @classmethod
    def from_run(cls, run: str | Path) -> Trainer:
        """The trainer of run folder ``run`` with its env and learner restored from the
        checkpoint, ready to inspect or play (nothing is trained). Raises ``ValueError``
        when the folder holds no ``config.json`` and ``checkpoint/``.

        Examples:
            >>> import tempfile
            >>> from torchrl_falcon.trainers.config import apply_overrides, ExperimentConfig
            >>> out = tempfile.mkdtemp()
            >>> _ = Trainer(apply_overrides(ExperimentConfig(), ["learner=random", "agents=2", "trials=2",
            ...     "seeds=2", "window=1", "progress=false", "logging.figures=false", f"out={out}"])).train()
            >>> Trainer.from_run(out).env.batch_size
            torch.Size([2])
            >>> cfg, recorder = Trainer.records_of(out)  # the records alone (see records_of)
            >>> cfg.trainer.seeds, recorder.completed().tolist()
            (2, [2, 2])
        """
        cfg = ExperimentConfig()
        cfg.trainer.resume = str(run)
        trainer = cls(cfg)
        trainer._build()
        return trainer

    @staticmethod
    def records_of(run: str | Path) -> tuple[ExperimentConfig, TrialRecorder]:
        """The config and the :class:`TrialRecorder` (every trial's record) of run folder
        ``run``, loaded from its checkpoint without building the env or the learner, so
        lighter than :meth:`from_run` for a run of large networks. Raises ``ValueError``
        when the folder holds no ``config.json`` and ``checkpoint/``. An example is in
        :meth:`from_run`'s.
        """
        folder = Path(run)
        if not (folder / "config.json").exists() or not has_checkpoint(folder):
            raise ValueError(f"run={str(run)!r} holds no config.json and checkpoint/ to read the records from")
        cfg = read_config(folder / "config.json")
        t, entry = cfg.trainer, ENVS[cfg.env]
        recorder = TrialRecorder(t.seeds, t.trials, t.window, entry.summarize, entry.group)
        Checkpoint(recorder=recorder).load(intact_checkpoint(folder))
        return cfg, recorder

    # ------------------------------------------------------------------ building
    def _build(self):
        cfg, t = self.cfg, self.cfg.trainer
        if t.threads:
            torch.set_num_threads(t.threads)
        torch.manual_seed(t.seed)
        entry = ENVS[cfg.env]
        if getattr(cfg.env_options, "lookahead", False) and not LEARNERS[cfg.learner].cls.supports_lookahead:
            raise ValueError(f"env.lookahead=true is an aid that learner={cfg.learner!r} does not apply; use a learner "
                             f"whose policy does ({sorted(k for k, v in LEARNERS.items() if v.cls.supports_lookahead)}) "
                             f"or env.lookahead=false")
        self.env = entry.make(cfg.env_options, batch_size=t.seeds, seed=t.seed, device=t.device)
        self.learner = LEARNERS[cfg.learner].cls(self.env, cfg.learner_options, t.seed + 1)
        self.recorder = TrialRecorder(t.seeds, t.trials, t.window, entry.summarize, entry.group)
        self.progress = _Progress()
        ckpt = intact_checkpoint(self.out) if t.resume else None
        env_state = dict(env=self.env) if entry.restores_env else {}
        if t.resume and entry.restores_env:
            # the env first: the collector's initial reset then resumes its interrupted trials.
            Checkpoint(env=self.env).load(ckpt)
        self.collector, self._handoff = step_collector(self.env, self.learner.policy,
                                                       t.seeds * self.learner.steps_per_batch)
        self.checkpoint = Checkpoint(**env_state, learner=self.learner, recorder=self.recorder,
                                     progress=self.progress, rng=GlobalRNGState())
        if t.resume:
            # the rest after the collector, whose construction may call the policy once.
            Checkpoint(learner=self.learner, recorder=self.recorder, progress=self.progress,
                       rng=GlobalRNGState()).load(ckpt)
        self.loggers = []
        for name in cfg.logging.loggers:
            if name == "csv":
                from torchrl.record.loggers import CSVLogger
                self.loggers.append(CSVLogger("logs", log_dir=str(self.out)))
            else:
                try:
                    import tensorboard  # noqa: F401
                except ImportError:
                    raise ValueError("logging.loggers includes 'tensorboard' but the tensorboard package is not "
                                     "installed; pip install 'torchrl-falcon[tensorboard]'") from None
                from torchrl.record.loggers import TensorboardLogger
                self.loggers.append(TensorboardLogger("tensorboard", log_dir=str(self.out)))

    # ------------------------------------------------------------------ loop
    def train(self) -> dict:
        t = self.cfg.trainer
        self.out.mkdir(parents=True, exist_ok=True)
        if not t.resume:
            save_config(self.cfg, self.out / "config.json")
            (self.out / "metrics.csv").unlink(missing_ok=True)
        self._build()
        if t.resume:
            completed = int(self.recorder.counts.min())
            if self._extend and completed > t.trials:
                self.collector.shutdown()
                raise ValueError(f"trials={t.trials} is below the {completed} trials that {self.out} has already "
                                 f"completed; give trials >= {completed}")
            self._trim_metrics()
            if self._extend:
                self._keep_summary(t.trials)  # the finished shorter run's summary is kept, not lost
                # the folder's config as a straight run of the new length would have saved it
                save_config(dataclasses.replace(self.cfg, trainer=dataclasses.replace(t, resume=None)),
                            self.out / "config.json")
            if completed >= t.trials:  # finished: nothing to train (no extra batch), the summary is rewritten
                self.collector.shutdown()
                return self._finish()
        # summary.json marks a finished run: a run that trains (afresh, resumed or extended)
        # has none until it finishes, so an interrupted extension never looks finished
        (self.out / "summary.json").unlink(missing_ok=True)
        bar = self._bar()
        previous = signal.signal(signal.SIGINT, self._on_sigint)
        interrupted = False
        try:
            last_ckpt = int(self.recorder.completed().min()) // max(t.checkpoint_every, 1)
            start = time.perf_counter() - self.progress.wall
            for _ in self.collector:
                batch = self._handoff.pop()  # one step [B] of every field
                self.learner.update(batch)
                ended = self.recorder.record(batch["next"], self.learner.nodes(), self.learner.epsilon())
                self.learner.end_trials(ended)
                active = batch.get((ENVS[self.cfg.env].group, "mask"), None)
                self.progress.agent_steps += int(active.sum()) if active is not None else batch.numel()
                self.progress.wall = time.perf_counter() - start
                rows = self.recorder.new_windows()
                if rows:
                    self._guard("metrics.csv and the loggers", self._log, rows)
                done = int(self.recorder.completed().min())
                if bar is not None:
                    if rows:
                        first = headline_metric(rows[-1])  # success, or return
                        bar.set_postfix({first: f"{rows[-1][first]:.3f}"}, refresh=False)
                    if done > bar.n:
                        bar.update(min(done, t.trials) - bar.n)
                for callback in self.callbacks:
                    callback(self, rows)
                if done >= t.trials:
                    break
                if t.checkpoint_every and done // t.checkpoint_every > last_ckpt:
                    last_ckpt = done // t.checkpoint_every
                    self._save("a checkpoint")
                if self._stop:
                    interrupted = True
                    break
        finally:
            signal.signal(signal.SIGINT, previous)
            self.collector.shutdown()
            if bar is not None:
                bar.close()
        self._save("the final checkpoint")
        if interrupted:
            print(f"interrupted: checkpoint saved; continue with `torchrl-falcon train resume={self.out}`")
            raise KeyboardInterrupt
        return self._finish()

    def _guard(self, what: str, write, *args) -> None:
        """Run ``write``; a full disk stops the run with a message (the last checkpoint stays intact)."""
        try:
            write(*args)
        except OSError as err:
            if err.errno != errno.ENOSPC:
                raise
            raise ValueError(f"no space left on the device while writing {what} in {self.out}: the run stopped; its "
                             f"last checkpoint is intact. Free some space, then `torchrl-falcon train "
                             f"resume={self.out}`") from None

    def _save(self, what: str) -> None:
        self._guard(what, save_checkpoint, self.checkpoint, self.out)

    def _on_sigint(self, signum, frame):
        if self._stop:  # a second Ctrl-C stops at once
            raise KeyboardInterrupt
        self._stop = True

    def _bar(self):
        if not self.cfg.trainer.progress:
            return None
        from tqdm.auto import tqdm

        return tqdm(total=self.cfg.trainer.trials, initial=int(self.recorder.completed().min()),
                    desc=f"{self.cfg.learner} on {self.cfg.env}", unit="trial", mininterval=1.0)

    def _trim_metrics(self) -> None:
        """Drop the metrics.csv rows logged after the checkpoint being resumed.

        A run killed without Ctrl-C (SIGKILL, a lost machine) has logged windows past its
        last checkpoint; the resumed run logs them again, so the old copies go.
        """
        path = self.out / "metrics.csv"
        if not path.exists():
            return
        with open(path, newline="") as f:
            lines = f.read().splitlines(keepends=True)
        keep = lines[: 1 + self.recorder.reported]
        if len(keep) < len(lines):
            with open(path, "w", newline="") as f:
                f.writelines(keep)

    def _log(self, rows: list[dict]) -> None:
        path = self.out / "metrics.csv"
        rate = self.progress.agent_steps / max(self.progress.wall, 1e-9)
        # the env's trial summary decides the metric columns (each with its _std over runs)
        columns = list(rows[0]) + ["wall_time", "agent_steps_per_s"]
        new = not path.exists()
        with open(path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore", restval="nan")
            if new:
                writer.writeheader()
            for row in rows:
                row = dict(row, wall_time=self.progress.wall, agent_steps_per_s=rate)
                writer.writerow(row)
                for logger in self.loggers:
                    for name in columns[1:]:
                        value = row.get(name, math.nan)
                        if not math.isnan(value):
                            logger.log_scalar(f"train/{name}", value, step=row["trial"])

    def _keep_summary(self, trials: int) -> None:
        """Before extending a finished run to ``trials``, move its ``summary.json`` (of fewer
        trials) to ``summary_<its trials>.json``, so the shorter run's figures stay on disk."""
        path = self.out / "summary.json"
        try:
            old = json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return
        if isinstance(old.get("trials"), int) and old["trials"] < trials:
            path.replace(self.out / f"summary_{old['trials']}.json")

    def _finish(self) -> dict:
        last = self.recorder.windows()[-1]
        summary = {"env": self.cfg.env, "learner": self.cfg.learner, "trials": self.cfg.trainer.trials,
                   "seeds": self.cfg.trainer.seeds, "window": self.cfg.trainer.window,
                   **{k: v for k, v in last.items() if k != "trial"},
                   "wall_time_s": self.progress.wall,
                   "agent_steps_per_s": self.progress.agent_steps / max(self.progress.wall, 1e-9)}
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        if self.cfg.logging.figures:
            from .plots import plot_runs

            plot_runs([self.out], self.out / "curves.png")
        return summary
