# Alternating Goal, all six methods with MiniGrid's own reward, 1 - 0.9 * t / T on reaching the goal
# (env.reward: minigrid; ebtl's default is a constant 1), for the teacher and its students alike, x 3
# seeds: does rewarding short episodes change the order of C1 (no transfer first)? Compare with
# alt_goal_main (constant reward, same seeds) by rank and success rate: the returns are in other units.
# 19 runs (1 teacher + 18 students), ~3.8M env steps: ~20 min on 2 cores.
#   ebtl study run studies/ablations/alt_goal_minigrid_reward.yaml --jobs 2
name: alt-goal-minigrid-reward
recipe: ../../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../../recipes/minigrid/alt_goal/teacher.yaml, seed: 0}
set: {env.reward: minigrid}
grids:
  - {seed: [0, 1, 2], transfer.method: [none, aa, finetune, ksrl, jsrl, ebtl], teacher.env.reward: [minigrid]}
