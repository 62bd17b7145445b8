# Imitation (behaviour cloning + DAgger) hyperparameters, keyed by env id (the rl-baselines3-zoo layout).
# Keys: the fields of baselines.imitation.ImitationConfig. Sized for a shared 2-core machine (< 60 min a run).
SlamGym/MdaDense-v0:
  total_steps: 40000
  n_envs: 4
  rollout_steps: 50
  grad_steps: 25
  batch_size: 16
  lr: 0.001
  buffer_size: 30000
  beta_start: 1.0
  beta_end: 0.0
  beta_decay_frac: 0.4
  assoc_weight: 2.0
  birth_rule: ungated_new
  eval_every: 6000
  eval_episodes: 2
  net: {d_model: 32, n_heads: 4, n_blocks: 1}
  env_kwargs: {clutter_density: 0.03, episode_steps: 300}

SlamGym/MdaDynamic-v0:
  total_steps: 24000
  n_envs: 4
  rollout_steps: 50
  grad_steps: 25
  batch_size: 16
  lr: 0.001
  buffer_size: 24000
  beta_start: 1.0
  beta_end: 0.0
  beta_decay_frac: 0.4
  assoc_weight: 2.0
  birth_rule: ungated_new
  eval_every: 6000
  eval_episodes: 2
  net: {d_model: 32, n_heads: 4, n_blocks: 1}
  env_kwargs: {episode_steps: 300}

# the "learning works" test and quick smoke runs
SlamGym/MdaCircle-v0:
  total_steps: 2000
  n_envs: 4
  rollout_steps: 50
  grad_steps: 20
  batch_size: 16
  lr: 0.002
  buffer_size: 4000
  beta_decay_frac: 0.5
  eval_every: 0
  eval_episodes: 1
  net: {d_model: 32, n_heads: 4, n_blocks: 1}
  env_kwargs: {episode_steps: 150}
