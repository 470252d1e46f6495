# AT-Net (extended) ablation (Table III): two more conv layers.
run:
  name: extended            # run directory name
embedding:
  extended: true            # extra conv layers in stages 2 and 3
