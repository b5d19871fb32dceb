# brax's SAC on obstacle-free collective transport (paper 001's task; the thesis lists SAC
# as future work), through jaxmarl_lab.learners.deep.brax_adapter: one shared per-robot
# policy and two shared per-robot Q-networks averaged over the robots. See docs/brax.md.
#
#   jaxmarl-lab train-brax configs/brax/transport_sac.yaml [train.num_timesteps=...]
experiment: transport_brax_sac
algorithm: sac
env:
  id: transport
  num_agents: 4
  max_agents: 4
  action_type: continuous
  max_cylinders: 0
  max_steps: 4500
network:                   # make_sac_networks
  hidden_layer_sizes: [256, 256]
  activation: relu
  pool_normalizer: true
train:                     # keyword arguments of brax.training.agents.sac.train
  num_timesteps: 2000000
  episode_length: 4500
  action_repeat: 10
  num_envs: 64
  num_eval_envs: 128
  num_evals: 11
  learning_rate: 3.0e-4
  discounting: 0.99
  batch_size: 256
  grad_updates_per_step: 8
  min_replay_size: 8192
  max_replay_size: 1000000
  normalize_observations: true
  reward_scaling: 0.1
  tau: 0.005
run:
  seed: 0
  out_dir: runs
