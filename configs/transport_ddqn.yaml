# DDQN with centralised training, decentralised execution on obstacle-free collective
# transport with 4 robots (paper 001, Sec. 3.2 and 4.1): the thesis's task at its control
# period (0.1 s, episodes of at most 4500 steps), its network (31 -> 64 -> 128 -> 9), gamma,
# buffer, batch and target schedule. Three changes for a 2-core CPU budget, measured in
# docs/deep_learners.md: 8 episodes side by side feed the one buffer (thesis: 1), Adam at
# 3e-4 (1e-4) and epsilon falling 4e-6 per step (1e-6). The best model is chosen over
# windows of 40 training episodes, not 10: with 10, a DDQN run kept a model from a lucky
# window of a degrading phase (90.6% greedy). For the thesis exactly:
#   learner.num_envs=1 learner.learning_rate=1e-4 learner.epsilon_decay=1e-6 learner.save_every=10
experiment: transport_ddqn
env:
  id: transport
  num_agents: 4
  max_agents: 4          # slots; evaluate with max_agents=10 num_agents=2..10
  action_type: discrete
  num_cylinders: 0
learner:
  id: ddqn
  num_envs: 8
  steps_per_chunk: 2000
  n_episodes: 1000
  save_every: 40
  learning_rate: 3.0e-4
  epsilon_decay: 4.0e-6
run:
  num_runs: 1
  checkpoint_every: 5
