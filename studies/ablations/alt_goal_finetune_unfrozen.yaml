# Alternating Goal, fine-tuning with the conv layers frozen (the paper's baseline) vs unfrozen (full
# fine-tuning; a public reproduction found it the strongest method) x 3 seeds, on both networks:
# grid_conv (frozen: the shared trunk) and towers (frozen: both conv towers, only the two linear
# heads learn), each with a teacher of the same arch (seed 0; shared with alt_goal_arch.yaml, and
# the frozen grid_conv runs are alt_goal_main's).
# 14 runs (2 teachers + 12 students), ~2.8M env steps: ~12 min on 2 cores.
#   ebtl study run studies/ablations/alt_goal_finetune_unfrozen.yaml --jobs 2
name: alt-goal-finetune-unfrozen
recipe: ../../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../../recipes/minigrid/alt_goal/teacher.yaml, seed: 0}
grids:
  - {transfer.method: [finetune], transfer.finetune.freeze_trunk: [true, false],
     arch: [{model.arch: grid_conv, teacher.model.arch: grid_conv}, {model.arch: towers, teacher.model.arch: towers}],
     seed: [0, 1, 2]}
