# Overcooked Simple Room, Recipe 2 -> 3,
# at a QUARTER of the paper's transfer horizon: every run is the first 5M steps of
# the paper's 20M-step run (train.stop_at; every schedule, the guidance decay and the reward shaping
# included, keeps the paper's horizons), so its curve is the paper's curve cut there. Six methods x
# 3 seeds against the paper's plain teacher at its checkpoint step (issue 25, step 2). Raising stop_at
# here (or `ebtl resume RUN --stop-at N`) continues the same runs.
# Cost: 19 runs, 109M env steps (the 19,008,000-step Recipe (OT) teacher and 18 x 5M): ~8.5 h of one
# core here (`--dry-run`, from the quarter 1 -> 3 study's measured 3,100-3,700 steps/s).
name: overcooked-simple-recipe-2to3-quarter
recipe: ../../recipes/overcooked/simple/recipe_2to3.yaml
teacher: {recipe: ../../recipes/overcooked/simple/teacher_ot.yaml, seed: 0}
set: {train.stop_at: 5000000}
grids:
  - {transfer.method: [none, aa, finetune, ksrl, jsrl, ebtl], seed: [0, 1, 2]}
