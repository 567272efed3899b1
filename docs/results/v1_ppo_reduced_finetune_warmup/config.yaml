algo: ppo
env_id: JamSegment-v1
physics: dem
timesteps: 20480
seed: 0
n_envs: 4
env_kwargs: {}
hyperparams:
  n_timesteps: 20480
  n_envs: 4
  policy: MlpPolicy
  n_steps: 256
  batch_size: 64
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.0001
  ent_coef: 0.0
  vf_coef: 0.5
  clip_range: 0.2
  max_grad_norm: 0.5
  target_kl: null
  normalize_advantage: true
  rescale_actions: true
  device: cpu
  policy_kwargs:
    net_arch:
      pi:
      - 64
      - 64
      vf:
      - 64
      - 64
    activation_fn: tanh
    log_std_init: -1.0
    ortho_init: true
  normalize:
    norm_obs: true
    norm_reward: true
    clip_obs: 10.0
    clip_reward: 10.0
  eval_freq: 10000
  eval_episodes: 16
  checkpoint_freq: 10000
  residual: bang-bang
  residual_scale: 0.3
  residual_params:
    vent_on: target
    mean_time: 1.0
    relax_delay: 0.0
  eval_deterministic: true
  eval_expected: true
  value_warmup_steps: 10240
training_seeds:
- 0
- 1
- 2
- 3
eval_seeds:
- 10000
- 10001
- 10002
- 10003
- 10004
- 10005
- 10006
- 10007
- 10008
- 10009
- 10010
- 10011
- 10012
- 10013
- 10014
- 10015
created: '2026-12-25T01:47:04'
versions:
  python: 3.11.7
  jamgym: 0.1.0
  stable_baselines3: 2.9.2
  torch: 2.13.0+cpu
  gymnasium: 1.4.0
  numpy: 2.4.6
init_from:
  model: models/ppo_v1_reduced/best_model.zip
  normalize: models/ppo_v1_reduced/best_vecnormalize.pkl
