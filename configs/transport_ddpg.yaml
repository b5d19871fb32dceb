# DDPG with centralised training, decentralised execution on obstacle-free collective
# transport with 4 robots (paper 001, Sec. 3.2 and 4.1), network 31 -> 400 -> 300 -> 2.
# The 400x300 actor-critic update costs ~13 ms here, so this config uses the "quick" preset
# of docs/deep_learners.md: a 0.5 s control period instead of 0.1 s with everything per
# second kept (wheel-speed change 0.5 cm/s per step, the same 1 cm/s^2; at most 900 steps,
# the same 450 s; gamma 0.99997^5 = 0.99985, the same discount per second). Also: 8 episodes
# side by side feed the one buffer, Adam at 3e-4, and soft target updates (tau 0.005; with
# the thesis's hard copy every 1000 steps TD3 reached 50% in the same budget).
experiment: transport_ddpg
env:
  id: transport
  num_agents: 4
  max_agents: 4          # slots; evaluate with max_agents=10 num_agents=2..10
  action_type: continuous
  num_cylinders: 0
  dt: 0.5
  delta: 0.5
  max_steps: 900
learner:
  id: ddpg
  num_envs: 8
  steps_per_chunk: 500
  n_episodes: 600
  gamma: 0.99985
  learning_rate: 3.0e-4
  buffer_size: 200000
  target_update: soft
run:
  num_runs: 1
  checkpoint_every: 5
