# One robot learning alone with Watkins Q(lambda) in the paper-002 grid world, set up to
# find the 14-step shortest path reliably (>= 95% of runs within 100 episodes): a constant
# learning rate and a fixed, warm softmax. The paper's adaptive rate alpha0 / (1 + visits)
# averages in the stale values of early exploration and is much slower to unlearn loops
# (see docs/gridworld.md and configs/gridworld_cq_lambda.yaml for the paper's settings).
experiment: gridworld_q_lambda
env:
  id: gridworld
  num_agents: 1
  max_steps: 5000
learner:
  id: q_lambda
  n_episodes: 100
  learning_rate: constant
  alpha0: 0.3
  gamma: 0.99
  lambda: 0.5
  exploration: softmax
  temperature: 0.5
  temperature_decay: 1.0
  steps_per_chunk: 1000
run:
  num_runs: 16
  checkpoint_every: 5
