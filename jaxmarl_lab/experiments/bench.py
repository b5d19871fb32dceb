"""``jaxmarl-lab bench``: throughput numbers, compile time apart from run time.

Entries so far: grid-world CQ(lambda) training (2 robots, paper 002) at 1, 64 and 1024
parallel runs, as learning updates per second (one update = one robot's env step and its
Q(lambda) update). Each figure is the median of ``repeats`` timed chunks after a warm-up
chunk that also measures the compile, with the spread (min-max) beside it.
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
from jaxmarl_lab.core.runner import init_states


def _gridworld_config(runs: int, steps: int) -> Resolved:
    return Resolved({
        "experiment": "bench-gridworld",
        "env": {"id": "gridworld", "num_agents": 2, "max_steps": 5000},
        "learner": {"id": "cq_lambda", "steps_per_chunk": steps, "n_episodes": 10_000},
        "run": {"num_runs": runs, "progress": False},
    })


def bench_gridworld(runs: int, steps: int, repeats: int) -> dict:
    cfg = _gridworld_config(runs, steps)
    learner = cfg.learner_spec.learner
    state = place_runs(init_states(cfg))
    chunk = jax.jit(jax.vmap(learner.train_chunk))
    t0 = time.perf_counter()
    compiled = chunk.lower(state).compile()
    compile_s = time.perf_counter() - t0
    state, _ = compiled(state)  # warm-up
    jax.block_until_ready(state)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, _ = compiled(state)
        jax.block_until_ready(state)
        times.append(time.perf_counter() - t0)
    updates = runs * 2 * steps
    rates = sorted(updates / t for t in times)
    return {
        "name": f"gridworld cq_lambda train, {runs} runs x 2 robots",
        "runs": runs,
        "compile_s": round(compile_s, 3),
        "updates_per_s": round(statistics.median(rates)),
        "updates_per_s_min": round(rates[0]),
        "updates_per_s_max": round(rates[-1]),
        "env_steps_per_s": round(statistics.median(rates) / 2),
    }


def run_bench(quick: bool = False, json_path: str | None = None) -> list[dict]:
    repeats = 3 if quick else 5
    results = []
    for runs in (1, 64, 1024):
        steps = 2000 if runs < 1024 else 500
        results.append(bench_gridworld(runs, steps, repeats))
        r = results[-1]
        print(f"{r['name']:48s} {r['updates_per_s']:>12,} updates/s "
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
