# Alternating Goal, fine-tuning with nothing frozen (the shared-trunk network, grid_conv) at 10 seeds,
# beside frozen-conv fine-tuning and no transfer at the same seeds, plain teacher (seed 0): the 3-seed
# number of alt_goal_finetune_unfrozen (AUC 0.81 [0.78, 0.85] in the first build; 0.784 rebuilt) in a report of its own. The frozen and
# no-transfer runs at seeds 0-9 are alt_goal_main_10seeds' (reused: the same resolved recipes), seeds 0-2 of the unfrozen ones
# alt_goal_finetune_unfrozen's. 31 runs (1 teacher + 30 students), ~6.2M env steps; 7 new where the
# database holds those studies (~1.4M env steps): ~6 min on 2 cores.
#   ebtl study run studies/ablations/alt_goal_finetune_unfrozen10.yaml --jobs 2
#   ebtl report curves --study studies/ablations/alt_goal_finetune_unfrozen10.yaml
name: alt-goal-finetune-unfrozen10
recipe: ../../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../../recipes/minigrid/alt_goal/teacher.yaml, seed: 0}
grids:
  - {transfer.method: [none], seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}
  - {transfer.method: [finetune], transfer.finetune.freeze_trunk: [true, false], seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}
