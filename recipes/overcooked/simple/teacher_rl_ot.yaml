# Recipe + Layout (OT) teacher, Simple Room: onion and tomato dispensers only, onion and tomato soups.
# Source task of Recipe + Layout Shift (2 => 2) (layout_2to2.yaml).
#   EBTL_ARTIFACTS=... ebtl teacher train recipes/overcooked/simple/teacher_rl_ot.yaml --db PATH
extends: [_layout.yaml, ../_teacher.yaml]
name: overcooked-simple-RL-OT-teacher
env:
  ingredients: [onion, tomato]
  recipes: [onion, tomato]
  shaping_horizon: 10000000    # appendix table: Simple Recipe + Layout (OT) LR 0.001, horizon 10M
train:
  # the paper's selected teacher checkpoint for Recipe + Layout Shift (2 => 2): the budget ends
  # there, so the run's final checkpoint (transfer.teacher_step null) is the paper's teacher
  steps: 12000000
energy:
  # OOD set of the energy-regularised variant (teacher_rl_ot_energy.yaml): 100 random-policy episodes
  # in the Recipe + Layout (TF) target (tomato and fish dispensers, tomato and fish soups). Positions
  # are drawn at every reset anyway (MiniGrid's "agent started in any room" has no counterpart here).
  ood_env: {ingredients: [tomato, fish], recipes: [tomato, fish]}
