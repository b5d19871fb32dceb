# A single robot learning with plain Watkins Q(lambda) in the paper-002 grid world.
experiment: gridworld_q_lambda
env:
  id: gridworld
  num_agents: 1
  max_steps: 5000
learner:
  id: q_lambda
  n_episodes: 100
  alpha0: 0.95
  gamma: 0.99
  lambda: 0.5
  exploration: softmax
  temperature: 0.2
  temperature_decay: 0.95
  temperature_min: 0.02
run:
  num_runs: 16
  checkpoint_every: 5
