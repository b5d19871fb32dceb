# brax's PPO on obstacle-free collective transport (paper 001's task; the thesis lists PPO
# as future work), through jaxmarl_lab.learners.deep.brax_adapter: one shared per-robot
# policy and value network, decentralised execution. See docs/brax.md for what every
# choice means and the numbers this config measured on the 2-core CPU.
#
#   jaxmarl-lab train-brax configs/brax/transport_ppo.yaml [train.num_timesteps=...]
experiment: transport_brax_ppo
algorithm: ppo
env:                       # the transport env's options, as in every config
  id: transport
  num_agents: 4
  max_agents: 4            # no unused slots: every slot is a robot (cheaper)
  action_type: continuous  # brax needs a Box action space
  max_cylinders: 0         # obstacle-free
  max_steps: 4500          # the thesis's time limit
network:                   # make_ppo_networks: one MLP per robot, shared
  policy_hidden_layer_sizes: [64, 64]
  value_hidden_layer_sizes: [64, 64]
  activation: swish
  pool_normalizer: true
train:                     # keyword arguments of brax.training.agents.ppo.train
  num_timesteps: 20000000
  episode_length: 4500     # = env.max_steps: brax's EpisodeWrapper is the time limit
  action_repeat: 10        # one decision per second (10 control steps of 0.1 s)
  num_envs: 256
  num_eval_envs: 128
  num_evals: 11
  learning_rate: 3.0e-4
  entropy_cost: 1.0e-3
  discounting: 0.99
  unroll_length: 16
  batch_size: 256
  num_minibatches: 8
  num_updates_per_batch: 4
  normalize_observations: true
  reward_scaling: 0.1
  gae_lambda: 0.95
  clipping_epsilon: 0.2
run:
  seed: 0
  out_dir: runs
