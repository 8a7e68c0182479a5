# Overcooked Simple Room, Recipe 1 -> 3, at a QUARTER of the paper's transfer horizon (the first 5M of
# the paper's 20M steps, as studies/overcooked/simple_recipe_1to3_quarter.yaml), EBTL and action
# advising guided by the energy-regularised Recipe (O) teacher: the paper's margins (m_in, m_out) =
# (12, 14), lambda 0.1 (teacher_o_energy.yaml), trained to the plain teacher's 9,004,800 steps.
# Compared with the quarter study's runs of the plain teacher (run both on one database: the report
# pairs them with its no-transfer runs of the same seed). 7 runs (1 teacher + 6 students), 39M env
# steps: ~2.5-3 h of one core here (docs/benchmarks.md; an energy teacher trains at ~0.9x a plain one).
name: overcooked-simple-recipe-1to3-quarter-energy
recipe: ../../recipes/overcooked/simple/recipe_1to3.yaml
teacher: {recipe: ../../recipes/overcooked/simple/teacher_o_energy.yaml, seed: 0}
set: {train.stop_at: 5000000}
grids:
  - {transfer.method: [ebtl, aa], seed: [0, 1, 2]}
