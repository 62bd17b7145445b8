# MaskablePPO hyperparameters, keyed by env id (the rl-baselines3-zoo layout). Keys: the fields of
# baselines.ppo.PPOConfig. The shipped PPO checkpoints are fine-tuned from the imitation checkpoints (--init).
SlamGym/MdaDense-v0:
  total_timesteps: 15360
  n_envs: 4
  n_steps: 64
  batch_size: 64
  n_epochs: 4
  learning_rate: 0.0001
  gamma: 0.9
  gae_lambda: 0.9
  clip_range: 0.1
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  eval_every: 5120
  eval_episodes: 2
  net: {d_model: 32, n_heads: 4, n_blocks: 1}
  env_kwargs: {clutter_density: 0.03, episode_steps: 300}

SlamGym/MdaDynamic-v0:
  total_timesteps: 7680
  n_envs: 4
  n_steps: 64
  batch_size: 64
  n_epochs: 4
  learning_rate: 0.0001
  gamma: 0.9
  gae_lambda: 0.9
  clip_range: 0.1
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  eval_every: 3840
  eval_episodes: 2
  net: {d_model: 32, n_heads: 4, n_blocks: 1}
  env_kwargs: {episode_steps: 300}

# smoke runs and tests (from scratch)
SlamGym/MdaCircle-v0:
  total_timesteps: 512
  n_envs: 2
  n_steps: 64
  batch_size: 64
  n_epochs: 2
  learning_rate: 0.0003
  eval_every: 0
  eval_episodes: 1
  net: {d_model: 16, n_heads: 2, n_blocks: 1}
  env_kwargs: {episode_steps: 100}
