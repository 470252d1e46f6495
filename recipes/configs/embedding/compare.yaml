# Job file of recipes/compare_embeddings.py, layered over base.yaml: every variant is trained with
# base.yaml + its variant file + the command-line overrides (same seed, data, iteration budget).
extends: base.yaml          # this file's keys layer over base.yaml (atnet_rl.config.load_config)
compare:
  variants: [atnet, tcn]    # variant files to train, in order
  reference: tcn            # "iterations to reach the reference's best validation error"
  root: runs/compare_embeddings  # results in <root>/<name>/ (one run dir per variant inside)
  name: default             # the comparison's name

# The CPU budget (small backbone, 64 px; docs/results.md has what it measured and how long it
# took). preset=paper replaces it with the paper's (see base.yaml).
train:
  max_iterations: 1500      # training iterations per net
  eval_every: 250           # validations per net: max_iterations / eval_every
eval:
  frame_stride: 2           # validation embeds every 2nd frame (evaluation embeds all)
