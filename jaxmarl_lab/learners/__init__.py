"""Learners: tabular/ (Q(lambda), CQ(lambda), ...) and deep/; each registers on import."""

from jaxmarl_lab.learners import deep  # noqa: F401
from jaxmarl_lab.learners.tabular import (  # noqa: F401
    cooperative_q,
    human_robot,
    independent_q,
    influence_value_q,
    joint_action_q,
    q_lambda,
    sarsa_lambda,
)
