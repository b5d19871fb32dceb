"""Deep CTDE learners (paper 001): one network shared by every robot, one replay buffer.

:mod:`.ctde` is the shared training loop, :mod:`.dqn` DQN and DDQN, :mod:`.actor_critic`
DDPG and TD3, :mod:`.replay` the buffer, :mod:`.networks` the networks of Fig. 3 and 4.
:mod:`.brax_adapter` trains the package's envs with brax's own PPO and SAC (imported on
use: it is not a registered learner).
"""

from jaxmarl_lab.learners.deep import actor_critic, dqn  # noqa: F401
