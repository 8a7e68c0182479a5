# Alternating Goal on 5x5 rooms (env.room_size 5: a 13x13 grid) for teacher and student, where no
# transfer reaches only ~31% success at 200K steps (3x3 rooms: 99%), so a teacher has more to speed
# up: no transfer, AA and EBTL x 3 seeds, plain teacher (seed 0, 200K steps on the 5x5 source).
# The recipes' 100-step episode limit stays (an optimal path is under 30 steps); the teacher's env
# label minigrid-alt_goal-source-r5 passes transfer.teacher_envs (minigrid-alt_goal-source*).
# 10 runs (1 teacher + 9 students), ~2.0M env steps: ~18 min on 2 cores (measured).
#   ebtl study run studies/ablations/alt_goal_5x5.yaml --jobs 2
name: alt-goal-5x5
recipe: ../../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../../recipes/minigrid/alt_goal/teacher.yaml, seed: 0, set: {env.room_size: 5}}
set: {env.room_size: 5}
grids:
  - {transfer.method: [none, aa, ebtl], seed: [0, 1, 2]}
