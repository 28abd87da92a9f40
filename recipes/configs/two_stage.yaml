# Two-stage recipe (recipes/two_stage.py): ES (recipes/es.py), then a local search from the ES
# champion read back from the registry: DPC (recipes/dpc.py, the default) or PPO fine-tuning
# (recipes/ppo.py, the paper's). Default: <= 30 min for both stages together on a 2-core machine
# (one torch thread). The paper's settings for a cluster: python recipes/two_stage.py preset=paper
# (the config group recipes/configs/preset/paper.yaml).
# What the policy observes (obs:, the paper's 108-vector by default): e.g. obs.zone_history=3 obs.forecast=perfect
# The defaults of every key (and what it means): recipes/configs/schema.py TwoStageConfig (--help
# lists them all); below only what this recipe sets differently, and why.
defaults:
  - two_stage_schema        # the dataclass schema (recipes/configs/schema.py TwoStageConfig): key names, types, defaults, ranges
  - _self_
  - preset: null            # preset=paper: the paper's settings for a cluster (recipes/configs/preset/paper.yaml)
output_dir: outputs/two_stage   # each recipe its own folder: the parent; the stages run in <run>/es and <run>/<local> (ppo or dpc)
