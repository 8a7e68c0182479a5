# Locked Room teacher: PPO on the unlocked source task (agent in the upper rooms, goal in the lower
# rooms, all doorways open), 800K steps (appendix).
extends: ../_gridworld.yaml
kind: teacher
name: locked_room-teacher
env:
  task: locked_room
  variant: source
train:
  steps: 800000
  checkpoint_every: 100000
  eval_every: 20000
energy:
  regularize: false
  ood_env: {variant: target, start_rooms: [1, 2, 3, 4]}
