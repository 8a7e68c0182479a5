# Overcooked Ring Room, Recipe 1 -> 3,
# at a QUARTER of the paper's transfer horizon: every run is the first 8.75M steps of
# the paper's 35M-step run (train.stop_at; every schedule, the guidance decay and the reward shaping
# included, keeps the paper's horizons), so its curve is the paper's curve cut there. Six methods x
# 3 seeds against the paper's plain teacher at its checkpoint step (issue 25, step 2). Raising stop_at
# here (or `ebtl resume RUN --stop-at N`) continues the same runs.
# Cost: 19 runs, 167.5M env steps (the 10,003,200-step Ring Recipe (O) teacher and 18 x 8.75M): ~13 h
# of one core here (`--dry-run`, from the quarter 1 -> 3 study's measured rates); the C8 study: AA and
# EBTL train first (runs train in grid order; identity is by configuration, so the order changes no
# run), so C8 can be read before the other four methods finish.
name: overcooked-ring-recipe-1to3-quarter
recipe: ../../recipes/overcooked/ring/recipe_1to3.yaml
teacher: {recipe: ../../recipes/overcooked/ring/teacher_o.yaml, seed: 0}
set: {train.stop_at: 8750000}
grids:
  - {transfer.method: [aa, ebtl, none, finetune, ksrl, jsrl], seed: [0, 1, 2]}
