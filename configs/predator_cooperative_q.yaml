# La, Lim, Sheng (paper 000), Sec. VI-A case 1: 15 prey robots learn with cooperative
# Q-learning (Algorithm 1, eq. 7) to agree on one of four safe places when a predator
# attacks. Episode phases: obstacles (iterations 0-400), lattice (400-800), predator attack
# (800-1200). Choices where the paper is silent: docs/predator_flocking.md.
experiment: predator_cooperative_q
env:
  id: predator_flocking
  max_agents: 15
  n_predators: 1           # case 2: 2
  n_obstacles: 2
  max_steps: 1200
  attack_step: 800
learner:
  id: cooperative_q
  n_episodes: 10
  steps_per_chunk: 600     # two chunks per episode
  alpha: 0.2
  gamma: 0.9
  w: 0.5
  aggregate: mean          # the printed eq. 7 sums; see the learner's docstring
  share: rows              # own_pair: the printed eq. 7 (see the docstring)
  epsilon: 0.0             # greedy (eq. 9); ties keep the held action (ties: keep)
run:
  seed: 0
  num_runs: 256
  checkpoint_every: 5
  max_to_keep: 3
  out_dir: runs
