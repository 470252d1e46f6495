# AT-Net Att123 (the paper's proposal): base.yaml as it is.
run:
  name: atnet               # run directory name
