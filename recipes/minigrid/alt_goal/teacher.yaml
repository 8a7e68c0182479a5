# Alternating Goal teacher: PPO on the source task (goal always in Room 1), 200K steps (appendix).
extends: ../_gridworld.yaml
kind: teacher
name: alt_goal-teacher
env:
  task: alt_goal
  variant: source
train:
  steps: 200000
energy:
  regularize: false
  # OOD set for the energy-regularised variant: random-policy episodes in the TARGET task,
  # agent started in any room (appendix "Sensitivity of Energy-Based Separation").
  ood_env: {variant: target, start_rooms: [1, 2, 3, 4]}
