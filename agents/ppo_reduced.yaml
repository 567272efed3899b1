# PPO overrides for training on the reduced-order segment (`--physics reduced`), keyed like
# agents/ppo.yaml; used as
#   jamgym train ppo --env JamSegment-v1 --physics reduced --hyperparams agents/ppo_reduced.yaml
# The reduced env runs ~2,000 control steps/s per core against ~9 for the DEM, so the budget
# is the 1M steps people train with, and the rollouts are larger: 8 envs x 256 steps =
# 2048 steps (~20 episodes) per update, 8 minibatches of 256, 10 epochs (80 gradient steps
# per update, ~490 updates). Evaluations and checkpoints every 50k steps (20 over the run).
# Everything else (residual on the retuned bang-bang, its parameters, the evaluation with
# the clipped Gaussian's mean, network, learning rate) is JamSegment-v1's, so the policy
# trained here is evaluated on the DEM with the same settings as the DEM-trained one.
JamSegment-v1:
  n_timesteps: 1000000
  n_envs: 8
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  eval_freq: 50000
  checkpoint_freq: 50000

# JamSegment3D-v0 on the reduced model: the planar run's budget and rollouts (1M steps, 8
# envs x 256 steps per update), with the 3D section's network and learning rate, as a
# residual on the default PID (the best 3D baseline on the DEM, -7.07 on seeds
# 20000-20019, docs/results/3d_baselines), 0.3 of the action range either way, as v0's.
# Model selection on 16 held-out episodes, with the clipped Gaussian's mean (as v1).
JamSegment3D-v0:
  n_timesteps: 1000000
  n_envs: 8
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  eval_freq: 50000
  eval_episodes: 16
  checkpoint_freq: 50000
  residual: pid
  residual_scale: 0.3
  eval_deterministic: true
  eval_expected: true
