# Simple Room (5x5 open floor, 182-long observation): the appendix table "Setup-specific learning
# rates and reward shaping horizons" gives LR 0.001 for every Simple config.
extends: ../_shared.yaml
env:
  layout: simple
ppo:
  lr: 0.001
