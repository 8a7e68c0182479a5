# Ring Room (corridor around a 2x3 island, 257-long observation): the appendix table "Setup-specific
# learning rates and reward shaping horizons" gives LR 0.0006 for every Ring config.
extends: ../_shared.yaml
env:
  layout: ring
ppo:
  lr: 0.0006
