"""Network measures of paper 000 (La, Lim, Sheng), Sec. IV-C and eq. 19, as read here.

The paper judges cooperative learning by whether the prey network keeps its shape: the
connectivity C(k) of eq. 11, the topology change T(k) of Algorithm 2 and the action sum A of
eq. 19. These are per-step functions of ONE episode's arrays (agent axes leading), pure,
jittable and vmappable (callers vmap over runs and scan or vmap over steps). The graph
measures (:func:`num_components`, :func:`connectivity`, :func:`topology_change`,
:func:`topology`, :func:`neighbour_counts`) also take batch axes after the agent axes, the
layout the flocking world steps in (``adj: [n, n, *b]``, ``active: [n, *b]``): on a CPU a
batch of 1024 runs of 15 robots is 1.9x (C) and 3.7x (T) faster that way than vmapped over
a leading run axis, whose rows of n booleans XLA reduces one scalar loop at a time.

Every function takes an ``active: bool[n]`` mask (``[n, *b]`` with batch axes): an inactive
robot is not a vertex at all, it has no links, is not counted in n and scores zero.

Readings:

* eq. 10: j is a neighbour of i when 0 < ||p_j - p_i|| <= r_a and i != j; coincident robots
  (distance 0) are therefore not neighbours, the boundary r_a is. The matrix itself is
  :func:`jaxmarl_lab.dynamics.flocking.neighbours` (the control law needs it too).
* eq. 11 writes C = rank([c_ij]) / (n - 1) but argues from the graph Laplacian, whose rank is
  n minus the number of connected components. We use that: C = (n - components) / (n - 1),
  so C = 1 exactly when the active graph is connected (and C = 1 for n <= 1). Components are
  counted by boolean reachability, not by a rank/SVD.
* Algorithm 2's "number of index changes" (count unchanged, set changed) is read as the
  number of neighbours gained, which then equals the number lost.
* eq. 19 encodes action index a as E_v(a) = a + 1 (safe places numbered 1..4).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np


def _eye(n: int, like) -> jnp.ndarray:
    """``[n, n, 1, ...]``: the identity, broadcast over ``like``'s batch axes (after its
    first)."""
    return jnp.eye(n, dtype=bool).reshape((n, n) + (1,) * (jnp.ndim(like) - 1))


def _check_axes(adj, active) -> None:
    """``adj [n, n, *b]`` and ``active [n, *b]`` with the same batch axes: other shapes
    would broadcast into a wrong answer."""
    n, batch = jnp.shape(active)[0], jnp.shape(active)[1:]
    if jnp.shape(adj) != (n, n, *batch):
        raise ValueError(f"adjacency of shape {jnp.shape(adj)} does not match an active mask "
                         f"of shape {jnp.shape(active)}: expected {(n, n, *batch)}")


def _pair_mask(active, prev_active=None):
    """``[n, n, *b]``: both endpoints active (by ``prev_active`` if given), off-diagonal."""
    active = jnp.asarray(active, bool)
    rows = active if prev_active is None else jnp.asarray(prev_active, bool)
    return rows[:, None] & rows[None, :] & ~_eye(active.shape[0], active)


def _row_counts(*masks):
    """The true entries of each row (axis 1) of every ``[n, n, *b]`` mask, as int32, in one
    reduction: XLA's CPU backend otherwise fuses a lone row count into the sum over robots
    that follows it, as a scalar loop per output (5x slower for 15 robots x 1024 runs)."""
    zero = jnp.int32(0)
    return jax.lax.reduce(tuple(m.astype(jnp.int32) for m in masks), (zero,) * len(masks),
                          lambda x, y: tuple(u + v for u, v in zip(x, y)), (1,))


def neighbour_counts(adj) -> jnp.ndarray:
    """``int32[n, *b]``: |N_i^a|, the off-diagonal true entries of each row of ``adj``."""
    adj = jnp.asarray(adj, bool)
    return _row_counts(adj & ~_eye(adj.shape[0], adj[0]))[0]


def num_components(adj, active) -> jnp.ndarray:
    """``int32[*b]``: connected components of the active graph (links read as undirected).

    Reachability R = (A + I) squared ceil(log2 n) times (a static count), then a vertex is
    counted when it is the smallest index of its reachable set. Each row of R is packed into
    ``W = ceil(n / 32)`` uint32 words, so a squaring is an OR of rows, n^2 W word operations
    rather than an n^3 matrix product: 7x faster for 15 robots x 1024 runs on a CPU, where
    C(k) of every predator-phase step cost more than the env step itself."""
    _check_axes(adj, active)
    active = jnp.asarray(active, bool)
    n, tail = active.shape[0], (1,) * (active.ndim - 1)
    words_n = (n + 31) // 32
    a = jnp.asarray(adj, bool)
    a = (a | jnp.swapaxes(a, 0, 1)) & _pair_mask(active)
    reach = a | (_eye(n, active) & active[:, None])
    word = np.arange(n) // 32  # column j is bit j % 32 of word j // 32
    bit = jnp.asarray(np.arange(n, dtype=np.uint32) % 32).reshape((1, n) + tail)

    def pack(rows):  # [n, n, *b] bool -> [n, W, *b] uint32
        bits = jnp.where(rows, jnp.uint32(1) << bit, jnp.uint32(0))
        return jnp.stack([jax.lax.reduce(bits[:, 32 * w:32 * w + 32], jnp.uint32(0),
                                         jax.lax.bitwise_or, (1,)) for w in range(words_n)],
                         axis=1)

    def unpack(words):  # [n, W, *b] uint32 -> [n, n, *b] bool (only the n columns: a
        # 32-bit unpack sliced to n was 3.4x slower for 15 robots x 1024 runs)
        return ((words[:, word] >> bit) & 1).astype(bool)

    words = pack(reach)
    for _ in range(math.ceil(math.log2(n)) if n > 1 else 0):
        # row i |= row j for every j that row i reaches
        words = jax.lax.reduce(jnp.where(unpack(words)[:, :, None], words[None], jnp.uint32(0)),
                               jnp.uint32(0), jax.lax.bitwise_or, (1,))
    # a leader reaches no j < i: its words share no bit with the columns below it
    columns = np.arange(32 * words_n).reshape(words_n, 32)
    below = ((columns[None] < np.arange(n)[:, None, None]).astype(np.uint64)
             << np.arange(32, dtype=np.uint64)).sum(-1).astype(np.uint32)  # [n, W]
    below = jnp.asarray(below).reshape((n, words_n) + tail)
    leader = active & ~jnp.any((words & below) != 0, axis=1)
    return leader.sum(0).astype(jnp.int32)


def connectivity(adj, active) -> jnp.ndarray:
    """``float32[*b]``: C(k) of eq. 11 read as (n - components) / (n - 1) over active robots.

    The Laplacian rank is n - components, so C = 1 exactly when connected; C = 1 if n <= 1."""
    n_act = jnp.asarray(active, bool).sum(0).astype(jnp.float32)
    comps = num_components(adj, active).astype(jnp.float32)
    c = (n_act - comps) / jnp.maximum(n_act - 1.0, 1.0)
    return jnp.where(n_act <= 1.0, 1.0, c).astype(jnp.float32)


def topology_change(prev_adj, adj, active, prev_active=None) -> jnp.ndarray:
    """``int32[n, *b]``: T_i(k) of Algorithm 2; the network T(k) is ``.sum(0)``
    (:func:`topology`).

    |deg_k - deg_{k-1}| when the count changed; else the number of neighbours gained (= lost)
    when the set changed; else 0. Zero for inactive robots. ``prev_adj`` is masked by
    ``prev_active`` (default ``active``): with the default a robot that dropped out is simply
    not a vertex at either step; pass the previous mask to count its departure as a change."""
    _check_axes(prev_adj, active)
    _check_axes(adj, active)
    active = jnp.asarray(active, bool)
    prev = jnp.asarray(prev_adj, bool) & _pair_mask(active if prev_active is None
                                                     else prev_active)
    now = jnp.asarray(adj, bool) & _pair_mask(active)
    deg_prev, deg, gained = _row_counts(prev, now, now & ~prev)
    t = jnp.where(deg != deg_prev, jnp.abs(deg - deg_prev), gained)
    return jnp.where(active, t, 0).astype(jnp.int32)


def topology(prev_adj, adj, active, prev_active=None) -> jnp.ndarray:
    """``int32[*b]``: the network T(k) = sum_i T_i(k) of Algorithm 2."""
    return topology_change(prev_adj, adj, active, prev_active).sum(0).astype(jnp.int32)


def consensus_fraction(actions, active, num_actions: int) -> jnp.ndarray:
    """``float32``: share of active robots on the most chosen action; 0 with none active.

    ``num_actions`` is static (a Python int); actions are indices 0..num_actions-1."""
    active = jnp.asarray(active, bool)
    onehot = jnp.asarray(actions)[:, None] == jnp.arange(num_actions)[None, :]
    counts = (onehot & active[:, None]).sum(axis=0)
    n_act = active.sum()
    frac = counts.max() / jnp.maximum(n_act, 1)
    return jnp.where(n_act > 0, frac, 0.0).astype(jnp.float32)


def action_sum(actions, active) -> jnp.ndarray:
    """``int32``: A of eq. 19, sum of E_v(a) = a + 1 over active robots."""
    actions = jnp.asarray(actions).astype(jnp.int32)
    return jnp.where(jnp.asarray(active, bool), actions + 1, 0).sum().astype(jnp.int32)
