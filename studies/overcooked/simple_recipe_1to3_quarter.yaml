# Overcooked Simple Room, Recipe 1 -> 3, at a QUARTER of the paper's transfer horizon: every run is
# the first 5M steps of the paper's 20M-step run (train.stop_at; every schedule, the guidance decay
# and the reward shaping included, keeps the paper's 20M / 25M horizons), so its curve is the paper's
# curve cut at 5M, point by point. Six methods x 3 seeds against the paper's plain Recipe (O) teacher
# (9,004,800 steps). Raising stop_at here (or `ebtl resume RUN --stop-at N`) continues the same runs.
# Cost: 18 x 5M = 90M env steps, ~6 h of one core here (docs/benchmarks.md); issue 25, step (1).
name: overcooked-simple-recipe-1to3-quarter
recipe: ../../recipes/overcooked/simple/recipe_1to3.yaml
teacher: {recipe: ../../recipes/overcooked/simple/teacher_o.yaml, seed: 0}
set: {train.stop_at: 5000000}
grids:
  - {transfer.method: [none, aa, finetune, ksrl, jsrl, ebtl], seed: [0, 1, 2]}
