"""``jaxmarl-lab bench``: throughput numbers, compile time apart from run time.

Entries so far: grid-world CQ(lambda) training (2 robots, paper 002) at 1, 64 and 1024
parallel runs as one vmapped call, and 1024 runs the way the runner runs them (cache-sized
groups, see core/runner.py), as learning updates per second (one update = one robot's env
step and its Q(lambda) update). Each figure is the median of ``repeats`` timed chunks
after a warm-up chunk that also measures the compile, with the spread (min-max) beside it.
"""

from __future__ import annotations

import json
import platform
import resource
import statistics
import time

import jax

from jaxmarl_lab.core.config import Resolved
from jaxmarl_lab.core.devices import place_runs
from jaxmarl_lab.core.runner import group_size, init_states


def _gridworld_config(runs: int, steps: int) -> Resolved:
    return Resolved({
        "experiment": "bench-gridworld",
        "env": {"id": "gridworld", "num_agents": 2, "max_steps": 5000},
        "learner": {"id": "cq_lambda", "steps_per_chunk": steps, "n_episodes": 10_000},
        "run": {"num_runs": runs, "progress": False},
    })


def bench_gridworld(runs: int, steps: int, repeats: int, grouped: bool = False) -> dict:
    """Training throughput of ``runs`` runs: one vmapped call, or (``grouped``) the runner's
    cache-sized groups called one after another."""
    cfg = _gridworld_config(runs, steps)
    learner = cfg.learner_spec.learner
    state = init_states(cfg)
    size = group_size(cfg, state) if grouped else runs
    groups = [place_runs(jax.tree.map(lambda x, k=k: x[k:k + size], state))
              for k in range(0, runs, size)]
    chunk = jax.jit(jax.vmap(learner.train_chunk))
    t0 = time.perf_counter()
    compiled = chunk.lower(groups[0]).compile()
    compile_s = time.perf_counter() - t0

    def one_chunk(groups):
        out = [compiled(g)[0] for g in groups]
        jax.block_until_ready(out)
        return out

    groups = one_chunk(groups)  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        groups = one_chunk(groups)
        times.append(time.perf_counter() - t0)
    updates = runs * 2 * steps
    rates = sorted(updates / t for t in times)
    how = f", in groups of {size}" if grouped else ""
    return {
        "name": f"gridworld cq_lambda train, {runs} runs x 2 robots{how}",
        "runs": runs,
        "group_size": size,
        "compile_s": round(compile_s, 3),
        "updates_per_s": round(statistics.median(rates)),
        "updates_per_s_min": round(rates[0]),
        "updates_per_s_max": round(rates[-1]),
        "env_steps_per_s": round(statistics.median(rates) / 2),
    }


def run_bench(quick: bool = False, json_path: str | None = None) -> list[dict]:
    repeats = 3 if quick else 5
    results = []
    for runs, grouped in ((1, False), (64, False), (1024, False), (1024, True)):
        steps = 2000 if runs < 1024 else 500
        results.append(bench_gridworld(runs, steps, repeats, grouped))
        r = results[-1]
        print(f"{r['name']:64s} {r['updates_per_s']:>10,} updates/s "
              f"[{r['updates_per_s_min']:,} - {r['updates_per_s_max']:,}]  "
              f"compile {r['compile_s']:.2f} s", flush=True)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    meta = {"devices": [str(d) for d in jax.devices()], "jax": jax.__version__,
            "machine": platform.machine(), "peak_rss_mb": round(peak_mb, 1)}
    print(f"devices: {len(meta['devices'])} x {jax.devices()[0].platform}; "
          f"peak RSS {meta['peak_rss_mb']} MB")
    if json_path:
        with open(json_path, "w") as f:
            json.dump({"meta": meta, "results": results}, f, indent=2)
    return results
