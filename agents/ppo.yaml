# PPO hyperparameters for `jamgym train ppo`, keyed by environment id.
#
# `default` holds every key (Stable-Baselines3's PPO defaults where it has one); an env
# id's section overrides some of them (the dicts `policy_kwargs` and `normalize` are merged
# key by key). `--hyperparams FILE` overrides again, with a file of the same form (keyed by
# `default` / env id) or a flat mapping. Unknown keys are errors. Steps are env steps
# summed over the `n_envs` envs (SB3's `num_timesteps`); a run stops at the first rollout
# boundary (n_steps * n_envs) at or after its target.

default:
  n_timesteps: 1000000    # total env steps when --timesteps is not given
  n_envs: 1
  policy: MlpPolicy
  n_steps: 2048           # steps per env per rollout
  batch_size: 64
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4   # or "lin_3e-4": linear decay to 0 over the run
  ent_coef: 0.0
  vf_coef: 0.5
  clip_range: 0.2
  max_grad_norm: 0.5
  target_kl: null
  normalize_advantage: true
  rescale_actions: true   # learn actions in [-1, 1], mapped onto the env's Box
  device: cpu
  policy_kwargs:
    net_arch: {pi: [64, 64], vf: [64, 64]}
    activation_fn: tanh
    log_std_init: 0.0
    ortho_init: true
  normalize:              # VecNormalize
    norm_obs: true
    norm_reward: true
    clip_obs: 10.0
    clip_reward: 10.0
  eval_freq: 10000        # env steps between evaluations (0: none)
  eval_episodes: 10       # episodes per evaluation, held-out seeds 10000 + i
  # evaluations act with the policy's mean action (true) or sample its Gaussian (false,
  # noise from a fixed seed); saved with the model as jamgym evaluate's default for it
  eval_deterministic: true
  # with eval_deterministic: act with the mean of the clipped Gaussian, E[clip(a)], rather
  # than with clip(mean) (agents.residual.clipped_gaussian_mean); saved with the model too
  eval_expected: false
  checkpoint_freq: 10000  # env steps between checkpoints (0: only the final one)
  # residual PPO (agents/residual.py): the policy adds at most residual_scale (env action
  # units) to this controller's action (a name of agents.controllers.CONTROLLERS, its
  # arguments in residual_params) and sees that action; null: the policy is the action.
  # A residual policy always acts in [-1, 1] (rescale_actions does not apply)
  residual: null
  residual_scale: 0.3
  residual_params: {}
  # env steps at the start of a run whose updates train only the value function (the
  # actor's weights and log std frozen): for fine-tuning a policy (--init-from) whose value
  # function learnt other returns (another physics); 0: none
  value_warmup_steps: 0

# Budget: the DEM physics is slow (~9 control steps/s per core for the default segment,
# ~17/s on 2 cores with the native vector env), so the default run is 50k env steps: about
# an hour on a 2-core laptop. An episode is 100
# control steps; per-step rewards are about -0.01 to -0.3 (returns -1 to -30), with a rare
# large penalty (~-400) when the simulation diverges.
JamSegment-v0: &planar
  # ~500 episodes; the first rollout boundary at or after it is 50176 steps
  n_timesteps: 50000
  # the native vector env steps all segments in one call, in parallel over the cores:
  # 4 keeps 2 cores busy and gives 4 decorrelated episodes per rollout
  n_envs: 4
  # 256 steps per env = 1024 steps (~10 episodes) per update: ~49 PPO updates in the
  # budget (SB3's 2048 x 4 would give only 6); 256 > the 100-step episode, so most
  # advantages are computed over whole episodes rather than bootstrapped
  n_steps: 256
  # 16 minibatches of 64, 10 epochs: 160 gradient steps per update make the most of each
  # expensive sample, while the clip range (0.2) keeps each update small
  batch_size: 64
  n_epochs: 10
  # horizon 1 / (1 - gamma) = 100 steps = one episode: the payload comes at 40-60% of the
  # episode and the vacuum (time constant 0.15 s = 7.5 steps) must be raised before it
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  # no entropy bonus: exploration comes from log_std_init; a budget this small cannot
  # afford paying for extra randomness
  ent_coef: 0.0
  policy_kwargs:
    # a small MLP: the observation (124 entries) is a low-dimensional, well-scaled state
    net_arch: {pi: [64, 64], vf: [64, 64]}
    # std exp(-1) = 0.37 in [-1, 1] units (18% of the action range): wide enough to find
    # the targets' tendon range (40-80%), narrow enough to hold a shape; the fresh policy
    # starts at half vacuum and half actuation (rescale_actions)
    log_std_init: -1.0
  normalize:
    # positions (~0.1-1 L), velocities and flags differ in scale: normalise observations;
    # returns of -1 to -30 scaled to unit std condition the value loss; clip_reward bounds
    # the divergence penalty after scaling
    norm_obs: true
    norm_reward: true
  # 5 evaluations over the run (and one at step 0), each 8 episodes (800 env steps, one
  # batch of 8 envs: ~10% of the training time); checkpoints as often (at most ~10 min of
  # training lost to an interruption)
  eval_freq: 10000
  eval_episodes: 8
  checkpoint_freq: 10000
  # residual PPO on the default PID (agents/residual.py): from scratch, 50k steps of PPO
  # did not learn to track as well as the PID does (it lost to it by 0.23 +- 0.25; see
  # docs/controllers.md). On top of the PID the policy starts at its return and learns the correction:
  # when and how much to jam, and the tendon that the jam and the payload call for.
  # 0.3 of the action range either way: the vacuum from the gate's 0 / 0.4 to 0-0.7, the
  # tendon +- 0.45 N; with log_std_init -1 the exploration noise is 0.11 of the range
  residual: pid
  residual_scale: 0.3

# JamSegment-v1 (lateral tip load, dearer tendon, conditioned sleeve): the same segment,
# spaces and episode, so the same budget and hyperparameters as JamSegment-v0, but the
# residual's base is bang-bang, the best baseline there (it jams early and drops the
# tendon, which v1 rewards; the gated PID jams late). Measured on 10 seeds before training:
# bang-bang -5.77, pid -8.75, pid without jamming -9.66, never-jam -11.35.
#
# The base's gate vents only for a new target (`vent_on: target`), not for the error that
# the lateral load makes: with the gate's default (`error`), a residual that lowered the
# vacuum a little let the jammed segment yield under the load, the base then vented at
# 0.1 L of error and the segment collapsed (4 of 50 test episodes lost by 7-10 to
# bang-bang; docs/controllers.md). Bang-bang alone never vents on the 10 seeds above, either rule.
# Model selection on 16 held-out episodes rather than 8: over 8, the best and the last
# model differed by less than the test seeds' spread of their difference.
JamSegment-v1:
  <<: *planar
  residual: bang-bang
  # The base's hold is retuned for v1 (mean_time 1.0 s, relax_delay 0): at the jam bang-bang
  # holds a slow running mean of its relay (a small tendon) and lets it go at once. The
  # default (a 0.1 s mean held for 0.3 s) suits v0; on v1 it leaves the smallest target's
  # shape 0.056 L off. Measured on held-out seeds 10000-10029: -4.46 +- 1.35 against
  # -5.51 +- 0.79 with the defaults (+1.05 +- 0.15, 29/30 better; docs/controllers.md).
  residual_params: {vent_on: target, mean_time: 1.0, relax_delay: 0.0}
  eval_episodes: 16
  # Evaluate the policy PPO trains, without its noise: the mean of the clipped Gaussian.
  # The base acts at the bounds of the action box (bang-bang: tendon 0 or 1, vacuum 0 or
  # 1), so the env clips one side of the exploration noise and the policy PPO improves is
  # the clipped Gaussian. Its mean action, clip(mean), is a different policy; sampling it
  # adds noise that the chaotic jammed segment amplifies; E[clip(a)] is what the sampled
  # policy applies on average. Measured on 30 held-out episodes (seeds 10000-10029) with the
  # 40,960-step checkpoint of run out/runs/ppo_v1b: -4.54 with E[clip(a)], -5.08 sampled;
  # on 16 of them its mean action scored -7.31 (docs/controllers.md, "Results on JamSegment-v1").
  eval_deterministic: true
  eval_expected: true

# Budget: the 3D segment is dearer per control step than the planar one: its default
# control step is 0.1 s of physics (0.02 s x time_scale 5, see envs/jam_segment3d.py),
# about 1.7 env steps/s per core at half vacuum (2.6 vented; ~3-5 on 2 cores with the
# native vector env), against 8.6 for JamSegment-v0 measured alongside: 5x dearer. The
# default run is half the 2D run's steps, ~25k: about 2 hours on a 2-core laptop. Episodes are the 2D env's 100 control steps (10
# simulated s, the same dynamics per episode as in 2D); per-step rewards about -0.05 to
# -0.5.
JamSegment3D-v0:
  # ~250 episodes; the first rollout boundary at or after it is 25088 steps
  n_timesteps: 25000
  # 4 envs keep 2 cores busy in the native vector env (as in 2D)
  n_envs: 4
  # 128 steps per env = 512 steps (~5 episodes) per update: 49 PPO updates in the budget
  # (256 x 4 would leave only 24); 128 > the 100-step episode, so most advantages are
  # still computed over whole episodes
  n_steps: 128
  # 8 minibatches of 64, 10 epochs: 80 gradient steps per expensive update
  batch_size: 64
  n_epochs: 10
  # horizon 1 / (1 - gamma) = 100 steps = one episode, as in 2D (the vacuum lag, 0.75 s,
  # is again 7.5 steps)
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  ent_coef: 0.0
  policy_kwargs:
    # the observation has 187 entries (3 components per node), the action 5
    net_arch: {pi: [64, 64], vf: [64, 64]}
    # std exp(-1) = 0.37 in [-1, 1] units, as in 2D; the fresh policy starts at half
    # vacuum and half of every tendon (a straight pull along the axis, no bend)
    log_std_init: -1.0
  normalize:
    norm_obs: true
    norm_reward: true
  # evaluations at 0, ~8k, ~16k, ~24k steps and the end, 8 episodes each (800 env steps,
  # ~3-4 min); checkpoints every ~4k steps (~15-20 min of training)
  eval_freq: 8000
  eval_episodes: 8
  checkpoint_freq: 4000
