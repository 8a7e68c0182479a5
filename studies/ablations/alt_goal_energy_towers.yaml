# Alternating Goal energy teachers with the paper's network (model.arch: towers: separate actor and
# critic conv towers with linear heads) instead of ebtl's shared trunk with 64-wide tanh heads, the
# paper's margins (10, 15) and lambda 0.1, x 3 teacher seeds, each with an EBTL student of its seed.
# Why: with the shared trunk, the energy term saturates the policy head's tanh layer (17-79% of its
# units at |tanh| > 0.999 on every state in energy teachers, 0% in plain ones; 100% in the two
# collapsed Locked Room teachers of energy_margins.yaml, whose logits no longer depend on the state).
# Linear heads cannot saturate: does the energy teacher then keep its source success and separate?
# The no-transfer towers students are alt_goal_arch's (seeds 0-2); compare with alt_goal_teachers'
# energy teachers (shared trunk). 6 runs (3 teachers + 3 students), ~1.2M env steps: ~12 min on 2 cores.
#   ebtl study run studies/ablations/alt_goal_energy_towers.yaml --jobs 2
#   ebtl report paper studies/ablations/alt_goal_energy_towers.yaml studies/ablations/alt_goal_arch.yaml --pool-teacher-seeds --out OUT
name: alt-goal-energy-towers
recipe: ../../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../../recipes/minigrid/alt_goal/teacher.yaml, set: {energy.regularize: true, model.arch: towers}}
grids:   # one grid per seed: each student is guided by the teacher of its own seed
  - {transfer.method: [ebtl], model.arch: [towers], teacher.seed: [0], seed: [0]}
  - {transfer.method: [ebtl], model.arch: [towers], teacher.seed: [1], seed: [1]}
  - {transfer.method: [ebtl], model.arch: [towers], teacher.seed: [2], seed: [2]}
