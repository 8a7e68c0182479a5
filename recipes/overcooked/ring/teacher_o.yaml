# Recipe (O) teacher, Ring Room: all three dispensers, onion soup is the only recipe.
# Source task of Recipe Shift (1 => 3) (recipe_1to3.yaml).
#   EBTL_ARTIFACTS=... ebtl teacher train recipes/overcooked/ring/teacher_o.yaml --db PATH
extends: [_layout.yaml, ../_teacher.yaml]
name: overcooked-ring-O-teacher
env:
  ingredients: [onion, tomato, fish]
  recipes: [onion]
  shaping_horizon: 10000000    # appendix table: Ring Recipe (O) LR 0.0006, horizon 10M
train:
  # the paper's selected teacher checkpoint for Recipe Shift (1 => 3): the budget ends there, so the
  # run's final checkpoint (transfer.teacher_step null) is the paper's teacher
  steps: 10003200
energy:
  # OOD set of the energy-regularised variant (teacher_o_energy.yaml): 100 random-policy episodes
  # in the Recipe (OTF) target. Positions are drawn at every reset anyway (MiniGrid's "agent started
  # in any room" has no counterpart here).
  ood_env: {recipes: [onion, tomato, fish]}
