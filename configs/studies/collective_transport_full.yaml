# `jaxmarl-lab reproduce collective-transport --preset full`: every study of paper 001,
# Sec. 4.2 at the thesis's scale: 1000 training episodes per model at the 0.1 s control
# period (wheel changes of 0.1 cm/s per step, episodes of at most 4500 steps,
# gamma 0.99997, a 1e6 buffer, the thesis's networks), 500 test scenarios per cell with the
# 4500-step limit, models with 4 and 8 robots, 0% and 50% failures, 0 and 2 cylinders, the
# gate with its curriculum (0.5 m every 50 episodes). Kept from the shipped training configs
# (configs/transport_*.yaml, measured in docs/deep_learners.md): 8 episodes side by side per
# model, Adam at 3e-4, DQN's and DDQN's epsilon falling 4e-6 per step (thesis: 1e-6), greedy
# model selection, soft targets for DDPG and TD3. For the thesis's exploration schedule, add
#   learner_overrides: {DQN: [learner.epsilon_decay=1.0e-6], DDQN: [learner.epsilon_decay=1.0e-6]}
# Cost: the actor-critics' 400x300 updates make this days of CPU time; it is meant for a GPU
# (docs/devices.md). The quick preset is the laptop version.
experiment: collective-transport-full
learners:
  DQN: ../transport_dqn.yaml
  DDQN: ../transport_ddqn.yaml
  DDPG: ../transport_ddpg.yaml
  TD3: ../transport_td3.yaml
overrides:
  - env.dt=0.1
  - env.delta=0.1
  - env.max_steps=4500
  - learner.gamma=0.99997
  - learner.buffer_size=1000000
  - learner.n_episodes=1000
  - learner.steps_per_chunk=2000
  - run.checkpoint_every=5
seeds: 1
scenarios: 500
scalability: {train_robots: [4, 8], test_robots: [2, 4, 6, 8, 10]}
resilience: {train_robots: [4, 8], train_failures: [0.0, 0.5],
             test_failures: [0.0, 0.25, 0.5, 0.75]}
obstacles: {robots: 4, train_cylinders: [0, 2], test_cylinders: [2, 4]}
gate: {robots: 4, curriculum_every: 50}
