# Multi-view TCN baseline (Sermanet et al.), the paper's reference; ATNet-only keys are ignored.
run:
  name: tcn                 # run directory name
embedding:
  architecture: TCN         # the baseline net
