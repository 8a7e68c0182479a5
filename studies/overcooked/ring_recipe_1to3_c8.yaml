# Overcooked Ring Room, Recipe 1 -> 3, claim C8 alone: action advising and EBTL x 3 seeds at a QUARTER
# of the paper's transfer horizon (the first 8.75M steps of its 35M-step runs, train.stop_at; every
# schedule keeps the paper's horizons), guided by the paper's plain Ring teacher at its checkpoint step.
# The same runs as ring_recipe_1to3_quarter.yaml's AA and EBTL rows (identity is by configuration):
# run both on one database and that study finds these trained. Its own page because C8 needs only
# these two methods, and 7 runs fit what two cores do between two machine changes (the 19 of the full
# study do not): 62.5M env steps (the 10,003,200-step teacher and 6 x 8.75M), `--dry-run` for the estimate.
name: overcooked-ring-recipe-1to3-c8
recipe: ../../recipes/overcooked/ring/recipe_1to3.yaml
teacher: {recipe: ../../recipes/overcooked/ring/teacher_o.yaml, seed: 0}
set: {train.stop_at: 8750000}
grids:
  - {transfer.method: [aa, ebtl], seed: [0, 1, 2]}
