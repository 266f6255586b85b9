"""Per-trial records of parallel runs, and the paper's 100-trial window summaries."""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase


def minefield_trial_summary(final: TensorDictBase, group: str = "agents") -> dict[str, torch.Tensor]:
    """What one minefield trial produced, per ended field: ``final`` is ``("next", ...)`` ``[n]``.

    * ``success``: the fraction of the team's vehicles that reached the target (the
      paper's success rate of a team in a trial);
    * ``normalized_steps``: steps ÷ shortest path, averaged over the successful vehicles
      (NaN when none succeeded);
    * ``mine``, ``collision``, ``timeout``: fractions of vehicles that failed that way.
    """
    from ..envs.minefield import COLLISION, MINE, SUCCESS, TIMEOUT

    agents = final.get(group)
    outcome = agents.get("outcome")[..., 0]
    steps = agents.get("steps")[..., 0].float()
    shortest = agents.get("shortest_path")[..., 0].float().clamp(min=1)
    ok = outcome == SUCCESS
    norm = torch.where(ok, steps / shortest, 0.0).sum(-1) / ok.sum(-1)
    frac = lambda code: (outcome == code).float().mean(-1)  # noqa: E731
    return {"success": frac(SUCCESS), "normalized_steps": norm, "mine": frac(MINE),
            "collision": frac(COLLISION), "timeout": frac(TIMEOUT)}


def pursuit_trial_summary(final: TensorDictBase, group: str = "agents") -> dict[str, torch.Tensor]:
    """What one pursuit trial produced, per ended field (the team wins or fails together).

    ``success``, ``collision``, ``escape``, ``timeout``: 1 for the team's outcome;
    ``steps``: the trial's length when it was a capture (NaN otherwise), the paper's
    "steps to capture".
    """
    from ..envs.pursuit import COLLISION, ESCAPE, SUCCESS, TIMEOUT

    outcome = final.get("outcome")[..., 0]
    steps = final.get("step_count")[..., 0].float()
    ok = outcome == SUCCESS
    flag = lambda code: (outcome == code).float()  # noqa: E731
    return {"success": flag(SUCCESS), "steps": torch.where(ok, steps, torch.nan), "collision": flag(COLLISION),
            "escape": flag(ESCAPE), "timeout": flag(TIMEOUT)}


def return_trial_summary(final: TensorDictBase, group: str = "agents") -> dict[str, torch.Tensor]:
    """What one episode produced on an env without a success flag (Gym, PettingZoo, VMAS), per
    ended field: ``return``, the sum of its rewards (TorchRL's ``RewardSum``, the mean over
    agents and reward keys), and ``steps``, its length (``StepCounter``)."""
    sums = [final.get(key) for key in final.keys(True, True)
            if (key if isinstance(key, str) else key[-1]) == "episode_reward"]
    if not sums:
        raise KeyError("return_trial_summary reads 'episode_reward' (append torchrl's RewardSum to the env)")
    n = final.batch_size[0]
    ret = torch.stack([s.reshape(n, -1).float().mean(-1) for s in sums]).mean(0)
    return {"return": ret, "steps": final.get("step_count").reshape(n, -1)[:, 0].float()}


#: the trial metrics that are shares of the team's trials or vehicles, shown as percentages
RATES = ("success", "mine", "collision", "escape", "timeout")

#: what a window row or a run's summary holds beside its metrics
BOOKKEEPING = ("trial", "env", "learner", "trials", "seeds", "window")


def headline_metric(row: dict, skip=()) -> str | None:
    """The first metric of a window row or a run summary (``success``, or ``return`` where the
    env has no success flag), passing over the bookkeeping keys and ``skip``.

    >>> headline_metric({"trial": 100, "success": 0.5, "success_std": 0.1})
    'success'
    """
    return next((k for k in row if k not in BOOKKEEPING and k not in skip), None)


class TrialRecorder:
    """Records every trial of ``num_runs`` parallel runs, up to ``trials`` each.

    ``record`` is fed each collector batch; trials end at different steps in different
    fields, so each run keeps its own trial counter. Window ``w`` (trials
    ``[w·window, (w+1)·window)``) is summarized once every run has completed it: the
    mean over the window per run, then the mean and standard deviation over runs.

    Args:
        num_runs: ``B``, the parallel runs (fields).
        trials: trials per run that count as completed (:meth:`completed`, :meth:`windows`).
            A run that ends a trial or two past it (other fields were still finishing
            theirs) keeps those records too, so a resumed run extended to more trials
            (``Trainer(..., trials=N)``) reports the same windows as a straight run.
        window: trials per window.
        summarize: ``final_td -> {name: [n] tensor}``, what each field's trial produced,
            field by field (e.g. :func:`minefield_trial_summary`); it is given every field
            and the rows of those that just ended a trial are kept.
        group: the env's agent group.

    Examples:
        >>> from torchrl_falcon.envs import MinefieldEnv
        >>> env = MinefieldEnv(num_agents=2, batch_size=[4], seed=0)
        >>> rec = TrialRecorder(4, trials=3, window=1, summarize=minefield_trial_summary)
        >>> td = env.reset()
        >>> while rec.completed().min() < 3:
        ...     step, td = env.step_and_maybe_reset(env.rand_action(td))
        ...     _ = rec.record(step["next"])
        >>> [round(row["trial"]) for row in rec.windows()]
        [1, 2, 3]
    """

    def __init__(self, num_runs: int, trials: int, window: int, summarize, group: str = "agents"):
        self.num_runs, self.trials, self.window, self.summarize, self.group = num_runs, trials, window, summarize, group
        self.records: dict[str, torch.Tensor] = {}
        self.counts = torch.zeros(num_runs, dtype=torch.long)
        self._reported = 0

    def completed(self) -> torch.Tensor:
        return self.counts.clamp(max=self.trials)

    def record(self, next_td: TensorDictBase, nodes: torch.Tensor | None = None,
               epsilon: torch.Tensor | None = None) -> torch.Tensor:
        """Record the trials that ended in ``next_td`` (``[B]`` or ``[B, T]``); return the ended mask ``[B]``."""
        flat = next_td.ndim == 1
        done = next_td.get("done")[..., 0].cpu()  # [B, T]
        done = done[:, None] if flat else done
        any_ended = done.any(-1)
        for t in range(done.shape[1]):
            ended = done[:, t]
            if not ended.any():
                continue
            idx = ended.nonzero().squeeze(-1)
            # summarized over every field, then the ended ones kept: indexing the tensordict's
            # leaves first costs more than the summary
            final = next_td if flat else next_td[:, t]
            values = {k: v.detach().float().cpu()[idx] for k, v in self.summarize(final, self.group).items()}
            if nodes is not None:
                values["nodes"] = nodes.detach().float().reshape(self.num_runs, -1).mean(-1).cpu()[idx]
            if epsilon is not None:
                values["epsilon"] = epsilon.detach().float().reshape(self.num_runs, -1).mean(-1).cpu()[idx]
            slot = self.counts[idx]
            width = int(slot.max()) + 1
            for name, value in values.items():
                store = self.records.get(name)
                if store is None:
                    store = torch.full((self.num_runs, max(self.trials, width)), math.nan)
                elif store.shape[1] < width:  # past `trials`, or a run extended to more trials
                    grown = torch.full((self.num_runs, max(2 * store.shape[1], width)), math.nan)
                    grown[:, :store.shape[1]] = store
                    store = grown
                self.records[name] = store
                store[idx, slot] = value
            self.counts[idx] += 1
        return any_ended

    def windows(self, start: int = 0) -> list[dict[str, float]]:
        """Summaries of the completed windows from index ``start`` on (``mean`` and ``std`` per metric)."""
        rows = []
        done_windows = int(self.completed().min()) // self.window
        for w in range(start, done_windows):
            row = {"trial": (w + 1) * self.window}
            for name, store in self.records.items():
                per_run = store[:, w * self.window:(w + 1) * self.window].nanmean(-1)
                valid = per_run[~per_run.isnan()]
                row[name] = float(valid.mean()) if valid.numel() else math.nan
                row[name + "_std"] = float(valid.std(unbiased=False)) if valid.numel() else math.nan
            rows.append(row)
        return rows

    @property
    def reported(self) -> int:
        """How many windows :meth:`new_windows` has handed out (and the trainer has logged)."""
        return self._reported

    def new_windows(self) -> list[dict[str, float]]:
        """Windows completed since the last call."""
        rows = self.windows(self._reported)
        self._reported += len(rows)
        return rows

    def state_dict(self) -> dict:
        return {"records": {k: v.clone() for k, v in self.records.items()}, "counts": self.counts.clone(),
                "reported": self._reported}

    def load_state_dict(self, state: dict) -> None:
        self.records = {k: v.clone() for k, v in state["records"].items()}
        self.counts = state["counts"].clone()
        self._reported = int(state["reported"])
