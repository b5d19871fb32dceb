"""Eligibility traces of tabular learners, stored rate-weighted: w(s, a) = alpha(s, a) e(s, a).

Two stores with one interface, chosen by ``learner.trace_length``:

* dense (``None``): a ``[N, S, A]`` table; exact. Every update is a pass over all tables.
* a list of the last K visited pairs per agent (``K = trace_length``): an update touches K
  entries instead of S x A. A pair visited more than K steps ago is dropped, which loses a
  trace weight of at most alpha (gamma lambda)^K: with the paper's gamma = 0.99,
  lambda = 0.5 and K = 32, below 2e-10, under float32 resolution of the values. Config
  validation refuses a K whose (gamma lambda)^K exceeds 1e-6.

Pairs are flat indices ``s * A + a``. A pair visited twice within K steps has two entries
whose weights add up, which is what accumulating traces mean.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

#: largest (gamma lambda)^K a trace list may drop (checked on the configured values)
MAX_DROPPED_WEIGHT = 1e-6


@struct.dataclass
class TraceList:
    idx: jax.Array  # int32[N, K] flat pair of each entry
    w: jax.Array  # float32[N, K] its weight alpha e (0: empty)
    ptr: jax.Array  # int32[N] the slot written next (the oldest entry)


def init(num_agents: int, num_pairs: int, length: int | None):
    if length is None:
        return jnp.zeros((num_agents, num_pairs), jnp.float32)
    return TraceList(idx=jnp.zeros((num_agents, length), jnp.int32),
                     w=jnp.zeros((num_agents, length), jnp.float32),
                     ptr=jnp.zeros(num_agents, jnp.int32))


def visit(tr, pair, alpha, replacing: bool):
    """e(pair) += 1 (accumulating) or e(pair) = 1 (replacing); ``alpha`` 0 means no visit."""
    agents = jnp.arange(pair.shape[0])
    if not isinstance(tr, TraceList):
        if replacing:
            return tr.at[agents, pair].set(jnp.where(alpha > 0, alpha, tr[agents, pair]))
        return tr.at[agents, pair].add(alpha)
    w = tr.w
    if replacing:
        w = jnp.where((tr.idx == pair[:, None]) & (alpha[:, None] > 0), 0.0, w)
    visited = alpha > 0
    slot = tr.ptr
    return TraceList(
        idx=tr.idx.at[agents, slot].set(jnp.where(visited, pair, tr.idx[agents, slot])),
        w=w.at[agents, slot].set(jnp.where(visited, alpha, w[agents, slot])),
        ptr=jnp.where(visited, (slot + 1) % tr.idx.shape[1], slot),
    )


def apply(q, tr, delta):
    """Q + delta w, for every agent (q: ``[N, S * A]``)."""
    if not isinstance(tr, TraceList):
        return q + delta[:, None] * tr
    agents = jnp.arange(q.shape[0])[:, None]
    return q.at[agents, tr.idx].add(delta[:, None] * tr.w)


def pool(q_own, q_old, tr, share, learning):
    """Paper 004 eq. (4): agent i takes, entry by entry, the max over the agents j with
    ``share[i, j]`` (itself included); agents not learning keep ``q_old``.

    With a trace list only entries some agent's trace touched can change, and everywhere
    else the max already holds from the step before, so only those entries are pooled."""
    if not isinstance(tr, TraceList):
        pooled = jnp.where(share[:, :, None], q_own[None], -jnp.inf).max(axis=1)
        return jnp.where(learning[:, None], pooled, q_old)
    n = q_own.shape[0]
    touched = tr.idx.reshape(-1)  # [N * K]: every agent's traced pairs
    values = q_own[:, touched]  # [N(j), N * K]
    pooled = jnp.where(share[:, :, None], values[None], -jnp.inf).max(axis=1)  # [N(i), N*K]
    pooled = jnp.where(learning[:, None], pooled, q_old[:, touched])
    return q_own.at[jnp.arange(n)[:, None], touched].set(pooled)


def decay(tr, keep, factor):
    """e <- factor e where ``keep`` (greedy next action), else 0 (Watkins' cut)."""
    if not isinstance(tr, TraceList):
        return jnp.where(keep[:, None], factor * tr, 0.0)
    return tr.replace(w=jnp.where(keep[:, None], factor * tr.w, 0.0))


def rescale(tr, pair, ratio):
    """Multiply every weight of ``pair`` by ``ratio`` (its learning rate changed)."""
    if not isinstance(tr, TraceList):
        agents = jnp.arange(pair.shape[0])
        return tr.at[agents, pair].multiply(ratio)
    return tr.replace(w=jnp.where(tr.idx == pair[:, None], tr.w * ratio[:, None], tr.w))
