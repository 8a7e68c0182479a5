# Recipe (OT) teacher, Ring Room: all three dispensers, onion and tomato soups.
# Source task of Recipe Shift (2 => 3) (recipe_2to3.yaml).
#   EBTL_ARTIFACTS=... ebtl teacher train recipes/overcooked/ring/teacher_ot.yaml --db PATH
extends: [_layout.yaml, ../_teacher.yaml]
name: overcooked-ring-OT-teacher
env:
  ingredients: [onion, tomato, fish]
  recipes: [onion, tomato]
  shaping_horizon: 20000000    # appendix table: Ring Recipe (OT) LR 0.0006, horizon 20M
train:
  # the paper's selected teacher checkpoint for Recipe Shift (2 => 3): the budget ends there, so the
  # run's final checkpoint (transfer.teacher_step null) is the paper's teacher
  steps: 2400000       # (sic: far inside the 20M shaping horizon; shaping factor 0.88 at the end)
energy:
  # OOD set of the energy-regularised variant (teacher_ot_energy.yaml): 100 random-policy episodes
  # in the Recipe (OTF) target. Positions are drawn at every reset anyway (MiniGrid's "agent started
  # in any room" has no counterpart here).
  ood_env: {recipes: [onion, tomato, fish]}
