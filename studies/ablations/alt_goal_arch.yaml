# Alternating Goal, does the network matter? No transfer, AA and EBTL x model.arch grid_conv (ebtl's
# default: one shared conv trunk, 64-wide tanh heads, 43,960 parameters) vs towers (the paper's
# GridWorld net as a public reproduction read Fig. 8a: separate actor and critic conv towers with
# linear heads, 23,144 parameters on the 9x9 grid) x 3 seeds, each with a teacher of the same arch
# (seed 0; the grid_conv teacher and students are alt_goal_main's runs, reused).
# 20 runs (2 teachers + 18 students), ~4.0M env steps (2.0M of them alt_goal_main's): ~16 min on
# 2 cores.
#   ebtl study run studies/ablations/alt_goal_arch.yaml --jobs 2
name: alt-goal-arch
recipe: ../../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../../recipes/minigrid/alt_goal/teacher.yaml, seed: 0}
grids:
  # a mapping-valued axis pairs the student's arch with its teacher's (fine-tuning needs them equal)
  - {transfer.method: [none, aa, ebtl],
     arch: [{model.arch: grid_conv, teacher.model.arch: grid_conv}, {model.arch: towers, teacher.model.arch: towers}],
     seed: [0, 1, 2]}
