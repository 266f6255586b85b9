"""The fixed cost of one env step through TorchRL's ``Collector``, against an earlier revision.

Every learner runs behind the same ``Collector`` (one env step per batch, built as the trial
loop builds it: ``step_collector``, or an earlier revision's ``COLLECTOR_KWARGS``), so its per-step
bookkeeping and the env's step are a floor under every training. This benchmark times, with
a masked random policy on the 16×16 minefield:

* ``collector``: ms per ``next(iter(collector))`` (one step of all ``B`` fields, with the
  partial resets of the fields that ended);
* ``env``: the env alone, ``_step`` plus ``_reset`` of the ended fields (no TorchRL);
* ``floor``: the same collector over an env whose ``_step`` hands back a prepared output of
  the same keys and shapes, in which no field ends: what TorchRL itself costs per step at
  this key count, whatever the env does, before any reset;
* ``floor, 5 keys``: the same for an env of the fewest keys a masked learner needs
  (observation, action mask, reward, done, terminated): TorchRL's own floor for any env.

Each side (this checkout, and ``--base REV`` in a temporary git worktree) runs in its own
subprocess, alternated base / head / head / base; the faster of each side's two is tabled.

Run: ``python benchmarks/bench_step.py [--base REV] [--steps 2000] [--out docs/results/bench_step.md]``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from _machine import (ROOT, base_and_head, best_ms, cpu_name, emit, head_label, load_average,  # noqa: E402
                      run_side)

#: (fields B, vehicles K) of the table's rows
SIZES = ((1, 1), (10, 1), (10, 4), (10, 8), (64, 4))


def _collector(env, seed: int = 0):
    """One step of the trial loop's collector over ``env`` (built as the revision imported
    builds it), as a function."""
    from torchrl.collectors import Collector

    from torchrl_falcon.trainers import trial_loop
    from torchrl_falcon.trainers.learner import _MaskedRandomPolicy

    policy = _MaskedRandomPolicy(env.n_actions, "agents", seed)
    if hasattr(trial_loop, "step_collector"):  # the collector writes each step to a hand-off
        collector, handoff = trial_loop.step_collector(env, policy, env.batch_size[0])
        it = iter(collector)
        return lambda: (next(it), handoff.pop())
    it = iter(Collector(env, policy, frames_per_batch=env.batch_size[0], total_frames=-1,
                        auto_register_policy_transforms=False, **getattr(trial_loop, "COLLECTOR_KWARGS", {})))
    return lambda: next(it)


def _per_step_ms(step, steps: int, repeats: int = 3) -> float:
    """ms per call of ``step``: the fastest of ``repeats`` timed loops of ``steps`` calls (after one untimed loop)."""
    return best_ms(lambda: [step() for _ in range(steps)], repeats) / steps


def child(steps: int) -> None:
    """Time every size with the ``torchrl_falcon`` on ``sys.path``; print one JSON line."""
    import torch

    import torchrl_falcon
    from torchrl_falcon.envs import MinefieldEnv

    torch.set_num_threads(1)

    class FloorEnv(MinefieldEnv):
        """The minefield's specs, with ``_step`` / ``_reset`` returning one prepared output."""

        def _step(self, tensordict):
            return self._prepared_step.clone()

        def _reset(self, tensordict=None, **kwargs):
            return self._prepared_reset.clone()

    from tensordict import TensorDict
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase

    class MinimalEnv(EnvBase):
        """Observation, action mask, reward, done and terminated only, handed back prepared."""

        def __init__(self, B: int, K: int):
            super().__init__(batch_size=[B])
            group = lambda **kw: Composite(**kw, shape=(K,))  # noqa: E731
            flag = Categorical(2, shape=(1,), dtype=torch.bool)
            self.full_observation_spec_unbatched = Composite(agents=group(observation=Bounded(0.0, 1.0, (K, 18))))
            self.full_action_spec_unbatched = Composite(agents=group(action=Categorical(5, shape=(K,))))
            self.full_reward_spec_unbatched = Composite(agents=group(reward=Unbounded(shape=(K, 1))))
            self.full_done_spec_unbatched = Composite(done=flag, terminated=flag.clone())
            self.n_actions = 5
            agents = TensorDict(observation=torch.zeros(B, K, 18), action_mask=torch.ones(B, K, 5, dtype=torch.bool),
                                batch_size=[B, K])
            self._prepared = TensorDict(agents=agents, done=torch.zeros(B, 1, dtype=torch.bool),
                                        terminated=torch.zeros(B, 1, dtype=torch.bool), batch_size=[B])

        def _step(self, tensordict):
            out = self._prepared.clone()
            out["agents", "reward"] = torch.zeros(*self.batch_size, out["agents"].batch_size[-1], 1)
            return out

        def _reset(self, tensordict=None, **kwargs):
            return self._prepared.clone()

        def _set_seed(self, seed):
            pass

    out = {}
    for B, K in SIZES:
        env = MinefieldEnv(num_agents=K, batch_size=[B], seed=0)
        row = {"collector": _per_step_ms(_collector(env), steps)}
        td = env.reset()

        def raw():
            nonlocal td
            nxt = env._step(env.rand_action(td))
            done = nxt["done"]
            if done.any():
                nxt = env._reset(nxt.select().set("_reset", done))
            td = nxt

        row["env"] = _per_step_ms(raw, steps)
        floor = FloorEnv(num_agents=K, batch_size=[B], seed=0)
        floor._prepared_reset = MinefieldEnv._reset(floor)
        floor._prepared_step = MinefieldEnv._step(floor, floor.rand_action(floor._prepared_reset.clone()))
        row["floor"] = _per_step_ms(_collector(floor), steps)
        row["floor4"] = _per_step_ms(_collector(MinimalEnv(B, K)), steps)
        out[f"{B}x{K}"] = row
    print(json.dumps({"rows": out, "package": os.path.dirname(torchrl_falcon.__file__)}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", default=None, help="an earlier git revision to time beside this checkout")
    ap.add_argument("--steps", type=int, default=2000, help="timed collector steps per repeat (default 2000)")
    ap.add_argument("--out", default=None, help="also write the table as markdown here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.steps < 1:
        ap.error(f"--steps={args.steps} must be >= 1")
    if args.child:
        return child(args.steps)
    load = load_average()
    run = lambda root: run_side(root, __file__, ["--child", "--steps", str(args.steps)])["rows"]  # noqa: E731
    if args.base:
        fastest = lambda a, b: {size: {k: min(v, b[size][k]) for k, v in row.items()}  # noqa: E731
                                for size, row in a.items()}  # each measure of each side: the faster run
        base, head, rev = base_and_head(ap, args.base, run, fastest)
        against = f"base `{rev}` against this checkout ({head_label()}), alternated base / head / head / base"
    else:
        base, head = None, run(ROOT)
        against = f"this checkout ({head_label()})"
    lines = [f"Machine: {cpu_name()}, torch threads 1; {load}. {against}; masked random policy, "
             f"best of 3 × {args.steps} steps per run.", "",
             "| B | K | " + ("base collector ms | " if base else "") + "collector ms | "
             + ("speed-up | base env ms | " if base else "") + "env ms | TorchRL floor ms | floor, 5 keys ms | "
             "agent-steps/s |", "|---:|---:|" + ("---:|" * (8 if base else 5))]
    for size, row in head.items():
        B, K = size.split("x")
        cells = [B, K]
        if base:
            cells.append(f"{base[size]['collector']:.3f}")
        cells.append(f"{row['collector']:.3f}")
        if base:
            cells += [f"{base[size]['collector'] / row['collector']:.2f}x", f"{base[size]['env']:.3f}"]
        cells += [f"{row['env']:.3f}", f"{row['floor']:.3f}", f"{row['floor4']:.3f}",
                  f"{int(B) * int(K) / row['collector'] * 1e3:,.0f}"]
        lines.append("| " + " | ".join(cells) + " |")
    emit(f"`python benchmarks/bench_step.py {' '.join(sys.argv[1:])}`\n\n" + "\n".join(lines), args.out,
         "Env step through TorchRL's Collector")


if __name__ == "__main__":
    main()
