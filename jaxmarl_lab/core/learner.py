"""The learner interface every algorithm implements.

A learner is a stateless object; everything that changes lives in its ``TrainState`` pytree,
whose static fields (pytree_node=False) carry the env and the learner's static options, so
``train_chunk`` needs nothing but the state and jit caches on its structure. Many runs are
one leading run axis on the state: the runner vmaps ``init`` over keys (and traced
hyperparameters) and ``train_chunk`` over that axis.

Optional members: ``train_chunk_runs`` (:func:`chunk_over_runs`), ``report`` (figures),
``shared_policy`` (evaluate on another team), ``summary_bounds`` (``{name: (low, high)}``,
where one run's summary numbers lie, keyed by a flattened name's last part; a sweep cuts
its t intervals to them: ``experiments/sweep.py``, ``metric_bounds``).
"""

from __future__ import annotations

import functools
from typing import Any, Protocol

import jax


class Learner(Protocol):
    #: what the progress bar counts (for example "episodes")
    unit: str

    def init(self, key: jax.Array, env: Any, params: Any, config: Any, hyper: Any = None) -> Any:
        """A fresh TrainState for one run (``hyper`` overrides the traced hyperparameters)."""

    def train_chunk(self, state: Any) -> tuple[Any, dict[str, jax.Array]]:
        """A ``lax.scan`` over many env steps and updates, with per-chunk metrics.

        Metric values are arrays whose leading axis, if any, is the agent axis."""

    def act(self, state: Any, obs: jax.Array, key: jax.Array) -> jax.Array:
        """Greedy actions ``[num_agents]`` for evaluation."""

    def progress(self, state: Any) -> tuple[jax.Array, jax.Array]:
        """(units done, units planned) of one run; ``done >= planned`` means finished."""

    def summarize(self, state: Any) -> dict:
        """Headline numbers (host side) from a state batched over runs."""


def chunk_over_runs(learner):
    """The chunk of a batch of runs (leading run axis): the learner's own
    ``train_chunk_runs`` when it has one (for a layout vmap cannot give, such as the
    batch-last flocking world), else ``vmap(train_chunk)``. Either way run ``i`` computes
    what it computes alone."""
    return getattr(learner, "train_chunk_runs", None) or jax.vmap(learner.train_chunk)


#: ``donate_argnums`` of a compiled chunk: its state. XLA then writes the new state into
#: the old one's buffers; without it every chunk copies every leaf it does not write
#: afresh, and a run's episode records (10 000 episodes of a Q(lambda) bench run: 130 MB
#: over 1024 runs) cost a sixth of its chunk. The caller must not read the state it passed.
CHUNK_DONATE = (0,)


@functools.cache
def compiled_chunk(learner):
    """``jit(chunk_over_runs(learner))`` with its state donated (:data:`CHUNK_DONATE`), one
    per learner per process, so every ``train`` of that learner (a reproduction's many
    points, a resume, the tests) shares its compilations (jit caches per function object and
    per input structure)."""
    return jax.jit(chunk_over_runs(learner), donate_argnums=CHUNK_DONATE)


@functools.cache
def compiled_progress(learner):
    """``jit(vmap(learner.progress))``, shared like :func:`compiled_chunk`."""
    return jax.jit(jax.vmap(learner.progress))
