# Kartoun et al. (RA 2005), model set I: robot 0 learns with CQ(lambda) and reads robot 1,
# which learns plain Q(lambda). Paper parameters (Sec. 4); the softmax schedule is ours
# (the paper gives none; see docs/gridworld.md).
experiment: gridworld_cq_lambda
env:
  id: gridworld
  num_agents: 2
  max_steps: 5000          # episode cut; first episodes of a random walk take ~650 steps
learner:
  id: cq_lambda
  collaborators: [[1], []] # 0-based: agent 0 takes the max with agent 1
  n_episodes: 100
  alpha0: 0.95             # alpha = alpha0 / (1 + visits(s, a))
  learning_rate: adaptive
  gamma: 0.99
  lambda: 0.5
  traces: accumulating
  exploration: softmax
  temperature: 0.2         # T0; T = T0 * decay^episodes
  temperature_decay: 0.95
  temperature_min: 0.02    # floor: a colder softmax locks agents into loops
  near_window: 10          # N_t
  steps_per_chunk: 1000
run:
  seed: 0
  num_runs: 16
  checkpoint_every: 5
  max_to_keep: 3
  out_dir: runs
