"""The two-agent coordination grid game of Barrios-Aranibar and Alsina (paper 003, Sec. 5).

"The grid world game starts with the agent one (A1) in position (5; 1) and agent two (A2)
in position (5; 5). The idea is to reach positions (1; 3) and (3; 3) at the same time in
order to finish the game. If they reach these final positions at the same time, they
obtain a positive reward (5 and 10 points respectively). However, if only one of them
reaches the position (3; 3) they are punished with a penalty value k. In the other hand,
if only one of them reaches position (1; 3) they are not punished." The optimal equilibria
are "those that lead agents to obtain 10 points in four steps".

Reading (docs/coordination_games.md has the reasons): both agents standing on (1, 3) at
the same time end the game with 5 points each, both on (3, 3) with 10 each. Four steps is
then exactly the distance of both starts to (3, 3), so the optimum is both agents meeting
in the centre after four moves, and the game is a spatial penalty game: the centre pays
most but punishes a lone arrival, the top cell pays less but is safe.

Choices where the text is silent, each an option:

* Coordinates are the text's 1-based (row, column), row 1 at the top, on a ``size`` x
  ``size`` grid (default 5, the smallest that holds every named cell). Actions: 0 north
  (row - 1), 1 west, 2 south, 3 east, and 4 stay with ``allow_stay``.
* Moves are simultaneous (``moves: simultaneous``); ``alternating`` lets only agent
  ``t mod 2`` move at step t.
* A move off the grid is refused (the agent stays), with reward ``reward_wall`` (0).
* Agents may share a cell (they must, to meet on a target). ``collisions: block`` refuses
  both moves when they would end on the same non-target cell.
* The penalty k is paid to both agents (the game is common-payoff, "equitable rewards")
  at every step on which exactly one agent stands on (3, 3); the game goes on, unless
  ``solo_centre_ends``. Every other step pays ``reward_step`` (0).
* Episodes are cut at ``max_steps`` (50) steps (truncation, so a random pair of walkers,
  which needs hundreds of steps to meet on a target, cannot stall a scan). The cut is the
  traced ``params.max_steps``; the env's static ``max_steps`` (the same number from the
  options) bounds the learners' evaluation scans.

``info["outcome"]`` is 1 when the episode ended on (3, 3), 2 on (1, 3), 0 otherwise.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from pydantic import Field, field_validator, model_validator

from jaxmarl_lab.core.config import Options
from jaxmarl_lab.core.env import Env
from jaxmarl_lab.core.registry import register_env
from jaxmarl_lab.core.spaces import Discrete

#: (d_row, d_col) of north, west, south, east, stay.
MOVES = np.array([[-1, 0], [0, -1], [1, 0], [0, 1], [0, 0]], dtype=np.int32)


@struct.dataclass
class CoordinationGridParams:
    reward_centre: jax.Array  # both agents on the centre target (10)
    reward_top: jax.Array  # both agents on the top target (5)
    k: jax.Array  # one agent alone on the centre target (penalty, <= 0)
    reward_step: jax.Array
    reward_wall: jax.Array
    max_steps: jax.Array  # episode cut (truncation); the env's static max_steps bounds scans


@struct.dataclass
class CoordinationGridState:
    pos: jax.Array  # int32[2, 2] 0-based (row, col)
    time: jax.Array  # int32 steps in this episode
    active: jax.Array  # bool[2]


@dataclasses.dataclass(frozen=True)
class CoordinationGrid(Env):
    """Two agents on a ``size`` x ``size`` grid; positions are the text's 1-based cells."""

    size: int = 5
    starts: tuple[tuple[int, int], tuple[int, int]] = ((5, 1), (5, 5))
    centre: tuple[int, int] = (3, 3)
    top: tuple[int, int] = (1, 3)
    max_steps: int = 50
    allow_stay: bool = False
    moves: str = "simultaneous"
    collisions: str = "allow"
    solo_centre_ends: bool = False
    params_type = CoordinationGridParams

    @property
    def num_agents(self) -> int:
        return 2

    @property
    def num_cells(self) -> int:
        return self.size * self.size

    @property
    def observation_space(self) -> Discrete:
        return Discrete(self.num_cells)

    @property
    def action_space(self) -> Discrete:
        return Discrete(5, nan_action=4) if self.allow_stay else Discrete(4)

    @property
    def fewest_steps_to_centre(self) -> int:
        """The shortest episode that can end with both agents on the centre: each walks its
        Manhattan distance d_i to it, both at once, or (alternating) agent 0 at steps 0, 2,
        ... and agent 1 at 1, 3, ... A bound on every such episode's length."""
        d0, d1 = (abs(r - self.centre[0]) + abs(c - self.centre[1]) for r, c in self.starts)
        if self.moves == "alternating":
            return max(2 * d0 - 1, 2 * d1, 0)
        return max(d0, d1)

    def cell(self, row, col):
        """Observation (flat cell index) of a 1-based (row, col)."""
        return (row - 1) * self.size + (col - 1)

    def default_params(self) -> CoordinationGridParams:
        return CoordinationGridParams(
            reward_centre=jnp.float32(10.0), reward_top=jnp.float32(5.0), k=jnp.float32(0.0),
            reward_step=jnp.float32(0.0), reward_wall=jnp.float32(0.0),
            max_steps=jnp.int32(self.max_steps))

    def _obs(self, pos):
        return (pos[:, 0] * self.size + pos[:, 1]).astype(jnp.int32)

    def reset(self, key, params):
        self.check_params(params)
        pos = jnp.asarray(self.starts, jnp.int32) - 1
        state = CoordinationGridState(pos=pos, time=jnp.int32(0), active=jnp.ones(2, bool))
        return self._obs(pos), state

    def step(self, key, state, actions, params):
        actions = self.check_step(actions, params)
        moves = jnp.asarray(MOVES)[actions]
        if self.moves == "alternating":
            moves = jnp.where((jnp.arange(2) == state.time % 2)[:, None], moves, 0)
        target = state.pos + moves
        inside = jnp.all((target >= 0) & (target < self.size), axis=-1)
        pos = jnp.where(inside[:, None], target, state.pos)
        centre = jnp.asarray(self.centre, jnp.int32) - 1
        top = jnp.asarray(self.top, jnp.int32) - 1
        if self.collisions == "block":
            same = jnp.all(pos[0] == pos[1])
            on_target = jnp.all(pos[0] == centre) | jnp.all(pos[0] == top)
            pos = jnp.where(same & ~on_target, state.pos, pos)
        at_centre = jnp.all(pos == centre, axis=-1)
        at_top = jnp.all(pos == top, axis=-1)
        both_centre, both_top = at_centre.all(), at_top.all()
        solo_centre = at_centre.any() & ~both_centre
        shared = jnp.where(both_centre, params.reward_centre,
                           jnp.where(both_top, params.reward_top,
                                     jnp.where(solo_centre, params.k, params.reward_step)))
        reward = shared + jnp.where(inside, 0.0, params.reward_wall)
        time = state.time + 1
        ended = both_centre | both_top | (solo_centre & self.solo_centre_ends)
        terminated = jnp.broadcast_to(ended, (2,))
        truncated = jnp.broadcast_to((time >= params.max_steps) & ~ended, (2,))
        outcome = jnp.where(both_centre, 1, jnp.where(both_top, 2, 0)).astype(jnp.int32)
        info = {"terminated": terminated, "truncated": truncated, "outcome": outcome,
                "solo_centre": solo_centre}
        new_state = state.replace(pos=pos, time=time)
        return (self._obs(pos), new_state, reward.astype(jnp.float32), terminated | truncated,
                info)


class CoordinationGridOptions(Options):
    """Options of ``make("coordination_grid", ...)``; cells are 1-based (row, col)."""

    size: int = Field(5, ge=3, le=32, description="grid side")
    # lists, not tuples: the resolved config goes through YAML and must compare equal
    start_1: list[int] = Field([5, 1], description="agent 1's start")
    start_2: list[int] = Field([5, 5], description="agent 2's start")
    centre: list[int] = Field([3, 3], description="the 10-point target, punishing")
    top: list[int] = Field([1, 3], description="the 5-point target, safe")
    k: float = Field(0.0, le=0, description="penalty while one agent alone is on the centre")
    reward_centre: float = 10.0
    reward_top: float = 5.0
    reward_step: float = 0.0
    reward_wall: float = 0.0
    max_steps: int = Field(50, ge=1, le=100_000, description="episode cut (truncation)")
    allow_stay: bool = Field(False, description="add a fifth action: stay")
    moves: Literal["simultaneous", "alternating"] = "simultaneous"
    collisions: Literal["allow", "block"] = Field(
        "allow", description="block: no two agents on one non-target cell")
    solo_centre_ends: bool = Field(False, description="a lone agent on the centre ends it")

    @field_validator("start_1", "start_2", "centre", "top")
    @classmethod
    def _positive(cls, cell):
        if len(cell) != 2:
            raise ValueError(f"a cell is a (row, col) pair, got {cell}")
        if min(cell) < 1:
            raise ValueError(f"cells are 1-based (row, col), got {cell}")
        return cell

    @model_validator(mode="after")
    def _check_cells(self):
        cells = {"start_1": self.start_1, "start_2": self.start_2, "centre": self.centre,
                 "top": self.top}
        for name, cell in cells.items():
            if max(cell) > self.size:
                raise ValueError(f"{name} = {cell} lies outside the {self.size}x{self.size} grid")
        if self.centre == self.top:
            raise ValueError("centre and top must be different cells")
        return self


def build(options: CoordinationGridOptions) -> tuple[CoordinationGrid, CoordinationGridParams]:
    env = CoordinationGrid(
        size=options.size, starts=(tuple(options.start_1), tuple(options.start_2)),
        centre=tuple(options.centre), top=tuple(options.top), max_steps=options.max_steps,
        allow_stay=options.allow_stay, moves=options.moves, collisions=options.collisions,
        solo_centre_ends=options.solo_centre_ends)
    params = CoordinationGridParams(
        reward_centre=jnp.float32(options.reward_centre),
        reward_top=jnp.float32(options.reward_top), k=jnp.float32(options.k),
        reward_step=jnp.float32(options.reward_step),
        reward_wall=jnp.float32(options.reward_wall), max_steps=jnp.int32(options.max_steps))
    return env, params


register_env("coordination_grid", CoordinationGridOptions, build,
             "two-agent coordination grid game, 5x5, penalty k on a lone centre (paper 003)")
