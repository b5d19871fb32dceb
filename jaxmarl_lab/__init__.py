"""jaxmarl_lab: JAX-accelerated, vectorised training for multi-robot learning.

    env, params = jaxmarl_lab.make("gridworld", num_agents=2)
    obs, state = env.reset(key, params)
    obs, state, reward, done, info = env.step(key, state, actions, params)
"""

from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.registry import list_envs, list_learners, make

__version__ = "0.1.0"
__all__ = ["ConfigError", "list_envs", "list_learners", "make", "__version__"]
