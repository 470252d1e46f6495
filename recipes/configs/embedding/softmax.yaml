# AT-Net (softmax) ablation (Table III): softmax over positions instead of the sigmoid.
run:
  name: softmax             # run directory name
embedding:
  normalization: softmax    # attention normalisation
