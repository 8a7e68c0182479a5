# Shared GridWorld settings: the paper's appendix table "Hyperparameters used for all GridWorld
# experiments", used by every MiniGrid teacher and student.
env:
  family: minigrid
  num_envs: 8          # parallel environments
  room_size: 3         # 9x9 grid: paths stay short enough for gamma = 0.9 (docs/envs_minigrid.md)
  max_steps: 100
  observation: full
model:
  arch: grid_conv      # three 2x2 convs 16-32-64 + max-pool, then policy and value heads
  hidden: 64
ppo:
  lr: 0.0005
  gamma: 0.9
  gae_lambda: 0.8
  clip_epsilon: 0.2
  vf_clip: 10.0
  vf_coef: 0.5
  entropy_coef: 0.01
  batch_size: 256
  minibatch_size: 128
  epochs: 4
  normalize_advantage: false
train:
  eval_every: 10000
  eval_episodes: 32
  checkpoint_every: 50000
energy:
  m_in: 10.0           # appendix: MiniGrid margins (10, 15)
  m_out: 15.0
