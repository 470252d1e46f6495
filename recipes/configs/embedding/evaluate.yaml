# Job file of recipes/evaluate_embedding.py, layered over base.yaml: the data block says where the
# dataset is, the eval block which splits and attributes are scored.
extends: base.yaml          # this file's keys layer over base.yaml (atnet_rl.config.load_config)
evaluate:
  checkpoints: []           # checkpoint files (bare command-line arguments are added to these)
  names: []                 # table names, one per checkpoint; []: the run names stored in them
  out: runs/evaluate_embedding/default  # gets table.md, table.json and the figures
  device: auto              # auto (cuda if available) | cpu | cuda
