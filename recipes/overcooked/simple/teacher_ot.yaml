# Recipe (OT) teacher, Simple Room: all three dispensers, onion and tomato soups.
# Source task of Recipe Shift (2 => 3) (recipe_2to3.yaml).
#   EBTL_ARTIFACTS=... ebtl teacher train recipes/overcooked/simple/teacher_ot.yaml --db PATH
extends: [_layout.yaml, ../_teacher.yaml]
name: overcooked-simple-OT-teacher
env:
  ingredients: [onion, tomato, fish]
  recipes: [onion, tomato]
  shaping_horizon: 15000000    # appendix table: Simple Recipe (OT) LR 0.001, horizon 15M
train:
  # the paper's selected teacher checkpoint for Recipe Shift (2 => 3): the budget ends there, so the
  # run's final checkpoint (transfer.teacher_step null) is the paper's teacher
  steps: 19008000
energy:
  # OOD set of the energy-regularised variant (teacher_ot_energy.yaml): 100 random-policy episodes
  # in the Recipe (OTF) target. Positions are drawn at every reset anyway (MiniGrid's "agent started
  # in any room" has no counterpart here).
  ood_env: {recipes: [onion, tomato, fish]}
