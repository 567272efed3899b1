# PPO overrides for fine-tuning a policy on the DEM that was trained on the reduced model
# (`--init-from`), keyed like agents/ppo.yaml; used as
#   jamgym train ppo --env JamSegment-v1 --init-from models/ppo_v1_reduced \
#       --hyperparams agents/ppo_finetune.yaml --timesteps 20480 --seed 0
# The transferred value function and return statistics were learnt on the reduced model's
# returns, so the first DEM updates would follow wrong advantages: the first 10,240 steps
# (10 updates of 1,024) train the value function only, the actor frozen; then both learn,
# at a third of the learning rate (1e-4), so that ten updates cannot move the policy far
# from the transferred one. A plain fine-tune at 3e-4 lowered the held-out return from
# -3.93 to -5.25 in 20,480 steps (docs/reduced.md).
# Measured with this file (2026-12-25, held-out DEM seeds 10000-10015): -3.93 at the start,
# -4.10 after the warm-up (the actor unchanged: VecNormalize's observation statistics moved
# with the DEM's observations), -4.58 at 20,480 steps: less loss than the plain fine-tune,
# no gain; the run's pick stays the transferred policy.
JamSegment-v1:
  value_warmup_steps: 10240
  learning_rate: 1.0e-4
