# Job file of recipes/compare_embeddings.py, layered over base.yaml: every variant is trained with
# base.yaml + its variant file + the command-line overrides (same seed, data, iteration budget).
compare:
  variants: [atnet, tcn]    # variant files to train, in order
  reference: tcn            # "iterations to reach the reference's best validation error"
  root: runs/compare_embeddings  # results in <root>/<name>/ (one run dir per variant inside)
  name: default             # the comparison's name

# The CPU budget (small backbone, 64 px): both nets trained and evaluated in about 20 minutes on
# two CPU cores. preset=paper replaces it with the paper's (see base.yaml).
train:
  max_iterations: 300       # iterations per net
  eval_every: 50            # validations per net: max_iterations / eval_every
data:
  augment: false            # no augmentation in this short budget: measured, with it neither net
                            # moves off the chance loss ln(32) within the first hundreds of steps
eval:
  frame_stride: 2           # validation embeds every 2nd frame (evaluation embeds all)
embedding:
  bn_momentum: 0.1          # TCN's batch norm at PyTorch's default momentum, as AT-Net's: the
                            # reference's 0.001 averages over ~1000 iterations, longer than this
                            # budget, and would leave TCN's eval-mode statistics near their init
