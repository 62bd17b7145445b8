# Imitation of the two-frame expert (baselines.deferral: birth_rule "defer"), with the echo features (net.echo).
# Keys: the fields of baselines.imitation.ImitationConfig. Use with --hyperparams baselines/hyperparams/imitation_defer.yml.
# Sized for one process on the shared 2-core machine (< 40 min a run: about 3 min per 1,000 steps at clutter 0.1
# with 64 slots at load ~10 on the Intel machine; 8,000 steps with 192 slots took 2.9 min at load ~3 on the AMD one).
# MdaDense at clutter 0.1: about 66 returns a frame, and 100-130 pending with a frame deferred, so the observation
# has 192 measurement slots. At the preset's 64 the pending measurements beyond the slots are CLUTTER: with a policy
# trained there, 39 % of the landmark returns of a validation episode were lost that way. new_weight 20 from the
# start, as for MdaDynamic.
SlamGym/MdaDense-v0:
  total_steps: 8000
  n_envs: 4
  rollout_steps: 50
  grad_steps: 25
  batch_size: 16
  lr: 0.001
  buffer_size: 8000
  beta_start: 1.0
  beta_end: 0.0
  beta_decay_frac: 0.4
  assoc_weight: 2.0
  birth_rule: defer
  eval_every: 4000
  eval_episodes: 1
  new_weight: 20.0
  net: {d_model: 32, n_heads: 4, n_blocks: 1, echo: true}
  env_kwargs: {clutter_density: 0.1, episode_steps: 300, max_measurements: 192}

SlamGym/MdaDynamic-v0:
  total_steps: 6000
  n_envs: 4
  rollout_steps: 50
  grad_steps: 25
  batch_size: 16
  lr: 0.001
  buffer_size: 6000
  beta_start: 1.0
  beta_end: 0.0
  beta_decay_frac: 0.4
  assoc_weight: 2.0
  new_weight: 20.0
  birth_rule: defer
  eval_every: 3000
  eval_episodes: 1
  net: {d_model: 32, n_heads: 4, n_blocks: 1, echo: true}
  env_kwargs: {episode_steps: 300}

# MRCLAM data set 7 (its barcodes as truth): one training robot per env, robots 1-4; robot 5 is held out of
# training and of the logged evaluations (which take robots 1-4 in turn, so they replay the training logs: a fit).
# Needs the data (SLAM_GYM_DATA).
SlamGym/Mrclam-v0:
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
  new_weight: 20.0
  birth_rule: defer
  eval_every: 12000
  eval_episodes: 4
  net: {d_model: 32, n_heads: 4, n_blocks: 1, echo: true}
  per_env_kwargs: [{robot: 1}, {robot: 2}, {robot: 3}, {robot: 4}]

# the learning-works test's scenario
SlamGym/MdaCircle-v0:
  total_steps: 320
  n_envs: 4
  rollout_steps: 40
  grad_steps: 15
  batch_size: 16
  lr: 0.003
  buffer_size: 2000
  beta_decay_frac: 0.5
  birth_rule: defer
  eval_every: 0
  eval_episodes: 1
  net: {d_model: 16, n_heads: 2, n_blocks: 1, echo: true}
  env_kwargs: {episode_steps: 80, clutter_density: 0.01}
