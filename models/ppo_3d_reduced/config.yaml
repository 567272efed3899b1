algo: ppo
env_id: JamSegment3D-v0
physics: reduced
timesteps: 1000000
seed: 0
n_envs: 8
env_kwargs:
  model: reduced
hyperparams:
  n_timesteps: 1000000
  n_envs: 8
  policy: MlpPolicy
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.0003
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
  eval_freq: 50000
  eval_episodes: 16
  checkpoint_freq: 50000
  residual: pid
  residual_scale: 0.3
  residual_params: {}
  eval_deterministic: true
  eval_expected: true
  value_warmup_steps: 0
training_seeds:
- 0
- 1
- 2
- 3
- 4
- 5
- 6
- 7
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
created: '2026-12-25T07:45:01'
versions:
  python: 3.11.7
  jamgym: 0.1.0
  stable_baselines3: 2.9.2
  torch: 2.13.0+cpu
  gymnasium: 1.4.0
  numpy: 2.4.6
