"""Repeated two-player matrix games: the penalty game, the climbing game, any payoff matrix.

Source: Barrios-Aranibar and Alsina, paper 003 Sec. 5 (Fig. 3a-b), with the matrices of
Claus and Boutilier, "The Dynamics of Reinforcement Learning in Cooperative Multiagent
Systems" (AAAI 1998) as INDEX.md gives them (row player a, column player b)::

    penalty (k <= 0):      climbing:
        10   0   k            11  -30   0
         0   2   0           -30    7   6
         k   0  10             0    0   5

One play of the game is one episode of one step: both agents choose an action at once,
each gets its payoff, the episode ends (``terminated``). The game has a single state, so
every observation is 0. The payoffs are a traced ``params`` leaf ``payoff[2, A, A]``
(``payoff[i, a, b]`` is agent i's reward for the joint action (a, b)), so a sweep over k is
a ``vmap`` over :func:`penalty_matrix` of a vector of k values.

Choices where the text is silent (docs/coordination_games.md):

* Both games are common-payoff (both agents receive the same number, "equitable rewards",
  Sec. 5). A config may give the column player its own matrix (``payoff_b``).
* "Optimal equilibrium" means a joint action whose summed payoff is the largest of the
  matrix; for the common-payoff games that is the best cell, e.g. (a0, b0) and (a2, b2) in
  the penalty game (the text's "(a3, b3)" is a typo for (a2, b2)). ``info["outcome"]`` is 1
  for such a joint action, 2 for any other, so learners can count convergence without
  knowing the game.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from pydantic import Field, model_validator

from jaxmarl_lab.core.config import Options
from jaxmarl_lab.core.env import Env
from jaxmarl_lab.core.registry import register_env
from jaxmarl_lab.core.spaces import Discrete

CLIMBING = np.array([[11.0, -30.0, 0.0], [-30.0, 7.0, 6.0], [0.0, 0.0, 5.0]], np.float32)


def penalty_matrix(k):
    """The penalty game's payoff for penalty ``k`` (traceable: k may be a traced scalar)."""
    k = jnp.asarray(k, jnp.float32)
    base = jnp.array([[10.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 10.0]], jnp.float32)
    corners = jnp.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], jnp.float32)
    return base + k * corners


def pure_nash_equilibria(payoff: np.ndarray) -> list[tuple[int, int]]:
    """Joint actions (a, b) where neither player gains by deviating alone (paper 003 eq. 8).

    ``payoff[2, A, B]``, or one ``[A, B]`` matrix for a common-payoff game."""
    payoff = np.asarray(payoff, float)
    if payoff.ndim == 2:
        payoff = np.stack([payoff, payoff])
    a_count, b_count = payoff.shape[1:]
    return [(a, b) for a, b in itertools.product(range(a_count), range(b_count))
            if payoff[0, a, b] >= payoff[0, :, b].max()
            and payoff[1, a, b] >= payoff[1, a, :].max()]


def optimal_joint_actions(payoff: np.ndarray) -> list[tuple[int, int]]:
    """Joint actions with the largest summed payoff (the optimal equilibria of the text)."""
    payoff = np.asarray(payoff, float)
    total = payoff.sum(0) if payoff.ndim == 3 else payoff
    return [tuple(int(v) for v in x) for x in np.argwhere(np.isclose(total, total.max()))]


@struct.dataclass
class MatrixGameParams:
    payoff: jax.Array  # float32[2, A, A]: payoff[i, a, b] is agent i's reward
    max_steps: jax.Array  # int32 1: every play ends its episode (read by generic tools)


@struct.dataclass
class MatrixGameState:
    time: jax.Array  # int32: plays so far in this episode (0 or 1)
    active: jax.Array  # bool[2]


@dataclasses.dataclass(frozen=True)
class MatrixGame(Env):
    """Two players, ``n_actions`` actions each, one state; an episode is one play."""

    n_actions: int = 3
    #: one play is an episode; learners read this to bound their evaluation scans
    max_steps: int = 1
    #: the grid shape of the (single) cell, so learners can treat both games alike
    num_cells: int = 1
    params_type = MatrixGameParams

    @property
    def num_agents(self) -> int:
        return 2

    @property
    def observation_space(self) -> Discrete:
        return Discrete(1)

    @property
    def action_space(self) -> Discrete:
        return Discrete(self.n_actions)

    def default_params(self) -> MatrixGameParams:
        return MatrixGameParams(payoff=jnp.stack([penalty_matrix(0.0)] * 2),
                                max_steps=jnp.int32(1))

    def reset(self, key, params):
        self.check_params(params)
        state = MatrixGameState(time=jnp.int32(0), active=jnp.ones(2, bool))
        return jnp.zeros(2, jnp.int32), state

    def step(self, key, state, actions, params):
        actions = self.check_step(actions, params)
        a, b = actions[0], actions[1]
        reward = params.payoff[:, a, b].astype(jnp.float32)
        total = params.payoff.sum(0)
        optimal = jnp.isclose(total[a, b], total.max())
        info = {"terminated": jnp.ones(2, bool), "truncated": jnp.zeros(2, bool),
                "outcome": jnp.where(optimal, 1, 2).astype(jnp.int32)}
        new_state = state.replace(time=state.time + 1)
        return jnp.zeros(2, jnp.int32), new_state, reward, info["terminated"], info


class MatrixGameOptions(Options):
    """Options of ``make("matrix_game", ...)``."""

    game: Literal["penalty", "climbing", "custom"] = Field(
        "penalty", description="penalty (with k), climbing, or custom (payoff)")
    k: float = Field(0.0, le=0, description="penalty of the penalty game's (a0,b2), (a2,b0)")
    payoff: list[list[float]] | None = Field(
        None, description="custom: the row player's (and, without payoff_b, both) payoffs")
    payoff_b: list[list[float]] | None = Field(
        None, description="custom: the column player's payoffs (default: payoff)")

    @model_validator(mode="after")
    def _check_payoff(self):
        if self.game != "custom":
            if self.payoff is not None or self.payoff_b is not None:
                raise ValueError(f"payoff matrices are read only with game = 'custom', "
                                 f"not game = {self.game!r}")
            return self
        if self.payoff is None:
            raise ValueError("game = 'custom' needs a payoff matrix")
        for name, m in (("payoff", self.payoff), ("payoff_b", self.payoff_b)):
            if m is None:
                continue
            n = len(m)
            if n < 2 or any(len(row) != n for row in m):
                raise ValueError(f"{name} must be a square matrix of at least 2x2, got {m!r}")
        if self.payoff_b is not None and len(self.payoff_b) != len(self.payoff):
            raise ValueError("payoff and payoff_b must have the same size")
        return self


def payoff_of(options: MatrixGameOptions) -> np.ndarray:
    """``payoff[2, A, A]`` of the options."""
    if options.game == "penalty":
        m = np.asarray(penalty_matrix(options.k))
        return np.stack([m, m])
    if options.game == "climbing":
        return np.stack([CLIMBING, CLIMBING])
    a = np.asarray(options.payoff, np.float32)
    b = a if options.payoff_b is None else np.asarray(options.payoff_b, np.float32)
    return np.stack([a, b])


def build(options: MatrixGameOptions) -> tuple[MatrixGame, MatrixGameParams]:
    payoff = payoff_of(options)
    return MatrixGame(n_actions=payoff.shape[1]), MatrixGameParams(
        payoff=jnp.asarray(payoff), max_steps=jnp.int32(1))


register_env("matrix_game", MatrixGameOptions, build,
             "repeated two-player matrix game: penalty, climbing or custom (paper 003)")
