"""The DDPG recipe's own parts (``recipes/ddpg_pour.py``), apart from the library it composes.

- :mod:`~atnet_rl.ddpg_recipe.config`: the types of its config, one dataclass per YAML block.
- :mod:`~atnet_rl.ddpg_recipe.factories`: one ``make_*`` per component, from the config.
- :mod:`~atnet_rl.ddpg_recipe.stages`: the stages before learning (input checks, demos, the
  expert video, the embedding), each reused when its output is on disk.
- :mod:`~atnet_rl.ddpg_recipe.report`: what a run leaves for a person (eval.json, curves, the
  video, throughput, the printed report).

The library (:mod:`atnet_rl.agents` and below) never imports this package.
"""
