"""Why the deep learners keep their own replay ring (docs/deep_learners.md, "Replay buffer").

Times one insert into a full buffer inside a jitted ``lax.scan``, as the learners do every
env step: ``jaxmarl_lab.learners.deep.replay`` against brax's ``UniformSamplingQueue``
(whose insert rolls the whole buffer once it is full). Prints microseconds per insert and
the ratio, measured in one run:

    python scripts/bench_replay.py [--capacities 10000 100000 1000000]
"""

import argparse
import time

import jax
import jax.numpy as jnp
from brax.training.replay_buffers import UniformSamplingQueue

from jaxmarl_lab.learners.deep import replay

FLOATS = 64  # one transport transition: 31 + 31 observation values, action, reward, flags
ITEMS = 32  # stored per env step: 8 episodes x 4 robots
STEPS = 200


def per_insert_us(fn, arg) -> float:
    jax.block_until_ready(fn(arg))  # compile
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        jax.block_until_ready(fn(arg))
        best = min(best, time.perf_counter() - start)
    return best / STEPS * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacities", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    args = parser.parse_args()
    items = jnp.ones((ITEMS, FLOATS))
    valid = jnp.ones(ITEMS, bool)
    for cap in args.capacities:
        ring = replay.init(cap, {"x": jnp.zeros(FLOATS)}).replace(size=jnp.int32(cap))
        queue = UniformSamplingQueue(cap, jnp.zeros(FLOATS), sample_batch_size=100)
        full = queue.init(jax.random.PRNGKey(0)).replace(insert_position=jnp.int32(cap))

        @jax.jit
        def ring_inserts(b):
            return jax.lax.scan(lambda b, _: (replay.add(b, {"x": items}, valid), None), b,
                                None, STEPS)[0]

        @jax.jit
        def brax_inserts(s):
            return jax.lax.scan(lambda s, _: (queue.insert_internal(s, items), None), s,
                                None, STEPS)[0]

        ours, theirs = per_insert_us(ring_inserts, ring), per_insert_us(brax_inserts, full)
        print(f"capacity {cap:>9,}: ring {ours:9.1f} us/insert   brax {theirs:9.1f} us/insert"
              f"   brax / ring {theirs / ours:6.0f}x", flush=True)


if __name__ == "__main__":
    main()
