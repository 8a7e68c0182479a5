# Recipe (O) teacher, Simple Room: all three dispensers, onion soup is the only recipe.
# Source task of Recipe Shift (1 => 3) (recipe_1to3.yaml).
#   EBTL_ARTIFACTS=... ebtl teacher train recipes/overcooked/simple/teacher_o.yaml --db PATH
extends: [_layout.yaml, ../_teacher.yaml]
name: overcooked-simple-O-teacher
env:
  ingredients: [onion, tomato, fish]
  recipes: [onion]
  shaping_horizon: 8000000     # appendix table: Simple Recipe (O) LR 0.001, horizon 8M
train:
  # the paper's selected teacher checkpoint for Recipe Shift (1 => 3): the budget ends there, so the
  # run's final checkpoint (transfer.teacher_step null) is the paper's teacher
  steps: 9004800
energy:
  # OOD set of the energy-regularised variant (teacher_o_energy.yaml): 100 random-policy episodes
  # in the Recipe (OTF) target. Positions are drawn at every reset anyway (MiniGrid's "agent started
  # in any room" has no counterpart here).
  ood_env: {recipes: [onion, tomato, fish]}
