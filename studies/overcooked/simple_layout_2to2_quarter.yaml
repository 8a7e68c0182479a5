# Overcooked Simple Room, Recipe + Layout 2 -> 2,
# at a QUARTER of the paper's transfer horizon: every run is the first 3M steps of
# the paper's 12M-step run (train.stop_at; every schedule, the guidance decay and the reward shaping
# included, keeps the paper's horizons), so its curve is the paper's curve cut there. Six methods x
# 3 seeds against the paper's plain teacher at its checkpoint step (issue 25, step 2). Raising stop_at
# here (or `ebtl resume RUN --stop-at N`) continues the same runs.
# Cost: 19 runs, 66M env steps (the 12M-step Recipe + Layout (OT) teacher and 18 x 3M): ~5 h of one
# core here (`--dry-run`, from the quarter 1 -> 3 study's measured 3,100-3,700 steps/s).
name: overcooked-simple-layout-2to2-quarter
recipe: ../../recipes/overcooked/simple/layout_2to2.yaml
teacher: {recipe: ../../recipes/overcooked/simple/teacher_rl_ot.yaml, seed: 0}
set: {train.stop_at: 3000000}
grids:
  - {transfer.method: [none, aa, finetune, ksrl, jsrl, ebtl], seed: [0, 1, 2]}
