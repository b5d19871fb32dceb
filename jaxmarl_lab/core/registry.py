"""Registries of environments and learners, with did-you-mean errors for unknown ids.

An env is registered with a pydantic model of its construction options (``extra="forbid"``)
and a builder ``options -> (env, params)``; ``make(env_id, **overrides)`` validates the
overrides against that model, so a typo in a key fails before anything compiles.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel

from jaxmarl_lab.core.errors import ConfigError, did_you_mean


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    id: str
    options: type[BaseModel]
    build: Callable[[Any], tuple[Any, Any]]
    description: str


@dataclasses.dataclass(frozen=True)
class LearnerSpec:
    id: str
    options: type[BaseModel]
    learner: Any
    description: str


_ENVS: dict[str, EnvSpec] = {}
_LEARNERS: dict[str, LearnerSpec] = {}


def register_env(env_id: str, options: type[BaseModel], build, description: str) -> None:
    _ENVS[env_id] = EnvSpec(env_id, options, build, description)


def register_learner(learner_id: str, options: type[BaseModel], learner, description: str):
    _LEARNERS[learner_id] = LearnerSpec(learner_id, options, learner, description)


def _load_builtins() -> None:
    # Importing the packages runs their register_* calls.
    import jaxmarl_lab.envs  # noqa: F401
    import jaxmarl_lab.learners  # noqa: F401


def env_spec(env_id: str) -> EnvSpec:
    _load_builtins()
    if env_id not in _ENVS:
        raise ConfigError(f"unknown env id {env_id!r}; {did_you_mean(env_id, _ENVS)}")
    return _ENVS[env_id]


def learner_spec(learner_id: str) -> LearnerSpec:
    _load_builtins()
    if learner_id not in _LEARNERS:
        raise ConfigError(
            f"unknown learner id {learner_id!r}; {did_you_mean(learner_id, _LEARNERS)}"
        )
    return _LEARNERS[learner_id]


def list_envs() -> list[str]:
    _load_builtins()
    return sorted(_ENVS)


def list_learners() -> list[str]:
    _load_builtins()
    return sorted(_LEARNERS)


def make(env_id: str, **overrides: Any) -> tuple[Any, Any]:
    """Build ``(env, params)`` for a registered env; overrides are its documented options."""
    from jaxmarl_lab.core.config import validate_model

    spec = env_spec(env_id)
    options = validate_model(spec.options, overrides, prefix="env")
    return spec.build(options)
