# Issue 29: ebtl_auto on Overcooked Simple Recipe 1 -> 3 at the quarter horizon of
# studies/overcooked/simple_recipe_1to3_quarter.yaml (the first 5M of the paper's 20M steps), the same
# plain Recipe (O) teacher, 3 seeds: compared there with EBTL (the paper's q) and no transfer, whose
# runs that study trains (same identity: run both studies on one database). 4 runs (the teacher reused),
# 15M env steps: ~1.5-2 h of one core here.
name: overcooked-simple-recipe-1to3-quarter-auto
recipe: ../../recipes/overcooked/simple/recipe_1to3.yaml
teacher: {recipe: ../../recipes/overcooked/simple/teacher_o.yaml, seed: 0}
set: {train.stop_at: 5000000}
grids:
  - {transfer.method: [ebtl_auto], seed: [0, 1, 2]}
