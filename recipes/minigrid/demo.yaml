# A short demo: the Alternating Goal teacher on a 40K-step budget (about a minute on a laptop core).
extends: alt_goal/teacher.yaml
name: demo-teacher
train:
  steps: 40000
  eval_every: 5000
  checkpoint_every: 20000
