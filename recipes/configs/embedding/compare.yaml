# Job file of recipes/compare_embeddings.py, layered over base.yaml: every variant is trained with
# base.yaml + its variant file + the command-line overrides (same seed, data, iteration budget).
compare:
  variants: [atnet, tcn]    # variant files to train, in order
  reference: tcn            # "iterations to reach the reference's best validation error"
  root: runs/compare_embeddings  # results in <root>/<name>/ (one run dir per variant inside)
  name: default             # the comparison's name
