# Overcooked Simple Room, Recipe 1 -> 3, at a QUARTER of the paper's transfer horizon (the first 5M of
# the paper's 20M steps), EBTL and action advising guided by an energy-regularised Recipe (O) teacher
# whose margins leave a gap: phi_in >= 14 and phi_out <= 12, i.e. the paper's numbers (12, 14) read in
# Liu et al. 2020's form (E_in <= -14, E_out >= -12 over E = -phi), where the paper's own (m_in, m_out)
# = (12, 14) over phi lets every score in [12, 14] satisfy both terms (docs/overcooked.md). On
# Alternating Goal such gap margins made the energy separate (AUROC 0.91-1.00; docs/results.md, C2).
# lambda 0.1 and the 9,004,800 teacher steps as teacher_o_energy.yaml. Run on the quarter study's
# database: the report pairs these students with its no-transfer runs of the same seed.
# 7 runs (1 teacher + 6 students), 39M env steps: ~3 h of one core here.
name: overcooked-simple-recipe-1to3-quarter-energy-gap
recipe: ../../recipes/overcooked/simple/recipe_1to3.yaml
teacher: {recipe: ../../recipes/overcooked/simple/teacher_o_energy.yaml, seed: 0,
          set: {energy.m_in: 14, energy.m_out: 12}}
set: {train.stop_at: 5000000}
grids:
  - {transfer.method: [ebtl, aa], seed: [0, 1, 2]}
