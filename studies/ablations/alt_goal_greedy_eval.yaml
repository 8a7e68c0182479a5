# Alternating Goal, all six methods evaluated with sampled (ebtl's default) vs greedy actions
# (train.eval_actions: greedy = argmax of the masked logits; the paper may evaluate greedily) x 3
# seeds, plain teacher (seed 0). Training is the same either way (evaluation has its own envs and
# draws) except JSRL, whose curriculum reads its evaluations; the sampled half and the teacher are
# alt_goal_main's runs, reused. 37 runs (1 teacher + 36 students), ~7.4M env steps (~3.6M new
# beside alt_goal_main): ~15 min on 2 cores after it.
#   ebtl study run studies/ablations/alt_goal_greedy_eval.yaml --jobs 2
name: alt-goal-greedy-eval
recipe: ../../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../../recipes/minigrid/alt_goal/teacher.yaml, seed: 0}
grids:
  - {transfer.method: [none, aa, finetune, ksrl, jsrl, ebtl], train.eval_actions: [sample, greedy],
     seed: [0, 1, 2]}
