"""TD-FALCON throughput: µs per agent-step (Q for every action + one learn) vs node count.

For G = 1 and G = 64 networks holding N = 100 / 1,000 / 5,000 committed nodes (inserted
directly, random templates; capped at N so that timing does not grow them), one agent-step is ``FusionART.q_values`` for one state (all
actions at once) plus one ``FusionART.learn`` of (state, action, (Q, 1 - Q)); the time is
divided by G. The same run measures:

* a memory-bandwidth roofline on the same weight tensors: the time to read every channel's
  ``[G, N, D]`` weights once (a sum), per network, times the number of weight passes an
  agent-step needs at the least (1: act and learn present the same state, so a fused
  kernel could score both in one pass);
* artlib's ``TD_FALCON`` (``get_actions_and_rewards`` for every action, then
  ``partial_fit`` of one sample), its network built by the same direct insertion. artlib
  needs every channel complement-coded (state 36, action 10, reward 2 dims); ours uses the
  policy's layout (state 28: complement-coded sonars + plain bearing one-hot, action 5
  one-hot, reward 2).

Run: ``python benchmarks/bench_falcon.py [--quick] [--out docs/results/bench_falcon.md]``.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from _machine import cpu_name  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from torchrl_falcon.modules import FusionART

DIMS, A = (28, 5, 2), 5
PARAMS = dict(alpha=0.001, beta=1.0, gamma=(0.5, 0.5, 0.0), rho=(0.5, 0.2, 0.5))


def random_state(G: int, gen: torch.Generator) -> torch.Tensor:
    s = torch.rand(G, 10, generator=gen)
    b = torch.nn.functional.one_hot(torch.randint(0, 8, (G,), generator=gen), 8).float()
    return torch.cat((s, 1 - s, b), -1)


def filled_net(G: int, N: int, device: str, params: dict = PARAMS, **switches) -> FusionART:
    """G networks of N random committed nodes (FusionART ``params`` and ``switches``)."""
    gen = torch.Generator().manual_seed(0)
    # capped at N with on_full="skip": learn still runs the whole search, but the node count
    # stays N while timing (random inputs would otherwise add a node almost every step).
    net = FusionART(DIMS, **params, **switches, num_networks=G, initial_capacity=N + 1, max_nodes=N,
                    on_full="skip", device=device)
    lo, hi = torch.rand(G, N, 10, generator=gen).sort(-1).values, torch.rand(G, N, 10, generator=gen)
    lo, hi = torch.minimum(lo, hi), torch.maximum(lo, hi)
    bearing = torch.nn.functional.one_hot(torch.randint(0, 8, (G, N), generator=gen), 8).float()
    q = torch.rand(G, N, 1, generator=gen)
    rows = [torch.cat((lo, 1 - hi, bearing), -1),
            torch.nn.functional.one_hot(torch.randint(0, A, (G, N), generator=gen), A).float(),
            torch.cat((q, 1 - q), -1)]
    for w, r in zip(net.weights, rows):
        w[:, :N] = r.to(device)
    net.num_committed.fill_(N)
    return net


def timeit(fn, min_time: float = 0.5, min_reps: int = 3) -> float:
    fn()
    reps, t0 = 0, time.perf_counter()
    while reps < min_reps or time.perf_counter() - t0 < min_time:
        fn()
        reps += 1
    return (time.perf_counter() - t0) / reps


def agent_step(net: FusionART, G: int, device: str):
    """One agent-step of ``net``'s G networks: Q for every action, then one learn (8 states in turn)."""
    gen = torch.Generator().manual_seed(1)
    xs = [random_state(G, gen).to(device) for _ in range(8)]
    acts = torch.nn.functional.one_hot(torch.randint(0, A, (G,), generator=gen), A).float().to(device)
    i = [0]

    def step():
        x = xs[i[0] % len(xs)]
        i[0] += 1
        q = net.q_values([x, None, None])
        qa = q.gather(1, acts.argmax(-1, keepdim=True))
        net.learn([x, acts, torch.cat((qa, 1 - qa), -1)])
        if device == "cuda":
            torch.cuda.synchronize()

    return step


def bench_ours(G: int, N: int, device: str) -> tuple[float, float]:
    net = filled_net(G, N, device)
    t = timeit(agent_step(net, G, device))
    rows = int(net.num_committed.max()) + 1
    ws = [w[:, :rows] for w in net.weights]

    def read():
        s = sum(w.sum() for w in ws)
        if device == "cuda":
            torch.cuda.synchronize()
        return s

    t_read = timeit(read)
    return t / G * 1e6, t_read / G * 1e6


def bench_artlib(N: int, reps: int) -> float | None:
    try:
        from artlib import FuzzyART, TD_FALCON
    except ImportError:
        return None
    rng = np.random.default_rng(0)
    mods = [FuzzyART(rho=r, alpha=0.001, beta=1.0) for r in PARAMS["rho"]]
    tf = TD_FALCON(*mods, gamma_values=np.array(PARAMS["gamma"]), channel_dims=[36, 10, 2])
    s = rng.random((N, 18))
    a = np.eye(A)[rng.integers(A, size=N)]
    q = rng.random((N, 1))
    cc = lambda v: np.concatenate((v, 1 - v), -1)  # noqa: E731
    tf.fusion_art.W = [[cc(s[j]), cc(a[j]), cc(q[j])] for j in range(N)]
    tf.fusion_art.labels_ = np.zeros(N, dtype=int)
    tf.fusion_art.is_fitted_ = True
    for m in mods:
        m.d_min_, m.d_max_ = np.zeros(A), np.ones(A)  # only the action module normalizes (raw one-hots)
        m.is_fitted_ = True
        m.weight_sample_counter_ = [1] * N
    actions = np.eye(A)

    def step():
        state = cc(rng.random(18))
        _, rewards = tf.get_actions_and_rewards(state, actions)
        act = cc(np.eye(A)[rng.integers(A)])[None]
        tf.partial_fit(state[None], act, cc(np.array([[0.5]])))

    step()  # numba compilation
    t0 = time.perf_counter()
    for _ in range(reps):
        step()
    return (time.perf_counter() - t0) / reps * 1e6


def machine(device: str) -> str:
    cpu = cpu_name()
    dev = torch.cuda.get_device_name() if device == "cuda" else f"CPU, {torch.get_num_threads()} threads"
    return f"{cpu}; {os.cpu_count()} cores; {dev}; torch {torch.__version__}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--quick", action="store_true", help="smaller node counts, fewer artlib reps")
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (1 avoids OpenMP thrashing on a shared, busy machine)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    nodes = (100, 1000) if args.quick else (100, 1000, 5000)
    lines = [f"Machine: {machine(args.device)}", "",
             "| G | nodes | ours µs/agent-step | roofline µs (1 read of the weights) "
             "| % of roofline | artlib µs/agent-step | ours faster by |",
             "|---|---|---|---|---|---|---|"]
    art, res = {}, {}
    for N in nodes:
        art[N] = bench_artlib(N, reps=3 if N <= 1000 else 1)
    for G in (1, 64):
        for N in nodes:
            ours, roof = bench_ours(G, N, args.device)
            res[G, N] = ours, roof
            a = art[N]
            lines.append(f"| {G} | {N} | {ours:.1f} | {roof:.2f} | {100 * roof / ours:.0f}% | "
                         f"{'n/a (artlib not installed)' if a is None else f'{a:.0f}'} | "
                         f"{'n/a' if a is None else f'{a / ours:.0f}x'} |")
            print(lines[-1], flush=True)
    ours64, roof64 = res[64, 1000]
    lines += ["", "Goals at 1,000 nodes: >= 1000x artlib: "
              + ("n/a (artlib not installed)" if art[1000] is None else
                 f"{art[1000] / res[1, 1000][0]:.0f}x at G=1, {art[1000] / ours64:.0f}x at G=64 per agent-step "
                 f"({'met' if art[1000] / ours64 >= 1000 else 'not met'})")
              + f"; >= 50% of the roofline at G=64: {100 * roof64 / ours64:.0f}% "
              f"({'met' if roof64 / ours64 >= 0.5 else 'not met'})."]
    lines += ["", "artlib: G = 1 only (one network per TD_FALCON object); its agent-step is "
              "get_actions_and_rewards (5 predicts) + partial_fit, network built by direct weight insertion."]
    text = "\n".join(lines)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write("# TD-FALCON benchmark (`benchmarks/bench_falcon.py`)\n\n" + text + "\n")


if __name__ == "__main__":
    main()
