# Two-stage recipe (recipes/two_stage.py): ES (recipes/es.py), then a local search from the ES
# champion read back from the registry: DPC (recipes/dpc.py, the default) or PPO fine-tuning
# (recipes/ppo.py, the paper's). Default: <= 30 min for both stages together on a 2-core machine
# (one torch thread).
defaults:
  - two_stage_schema        # the dataclass schema (recipes/configs/schema.py TwoStageConfig): key names, types, ranges
  - _self_
  - preset: null            # preset=paper: the paper's settings for a cluster (recipes/configs/preset/paper.yaml)
preset: null                # the preset this config came from (set by preset=<name>)
seed: 0
local: dpc                  # dpc | ppo. dpc: measured better validation cost in the same budget (README, "Two-stage")
run_name: null              # default: two_stage-<date>-<time>-s<seed>
output_dir: outputs/two_stage   # parent folder; the stages run in <run>/es and <run>/<local> (ppo or dpc)
threads: 1

budget:                     # wall-clock caps of the stages (s); each stage also stops at its own step budget below
  es_wall_time_s: 840       # 14 min cap for ES (the default ES plateaus after ~125 generations of 128 x 2)
  ppo_wall_time_s: 840      # 14 min cap for PPO (local=ppo; the issue's probe: 2.8M frames in 4 min on one quiet thread)
  dpc_wall_time_s: 840      # 14 min cap for DPC (local=dpc; ~1.3 s per step of 128 episodes on one quiet thread)

es:                         # the ES stage: recipes/configs/es.yaml plus these
  generations: 150          # past the ~125-generation plateau; the rest of the budget goes to PPO
  population_size: 128
  overrides: []             # any other key of es.yaml, e.g. ['es.sigma=0.03','es.episodes_per_member=4'] (quoted on the command line)

ppo:                        # the PPO stage: recipes/configs/ppo.yaml plus these
  init: run_best            # run_best: this run's best ES policy as registered (models:/bldg-es/<version>); champion: models:/bldg-es@champion
  total_env_steps: 5600000  # 2 x the probe's 2.8M frames (the split is not measured on a quiet machine, see README)
  overrides: []             # any other key of ppo.yaml, e.g. ['ppo.actor_lr=5e-6','model.init_std=0.05']

dpc:                        # the DPC stage (local=dpc): recipes/configs/dpc.yaml plus these
  init: run_best            # as ppo.init
  steps: 600                # gradient steps (the wall-time cap usually ends the stage first; the lr schedule spans these)
  overrides: []             # any other key of dpc.yaml, e.g. ['dpc.lr=3e-4','dpc.bptt_truncation=48']

validation:                 # shared by both stages (the curves join on one protocol)
  days: [[7, 2], [7, 7], [7, 10], [7, 14], [7, 17], [7, 21], [7, 24], [7, 29]]
  dr_seed: 7

tracking:
  enabled: true
  tracking_uri: null        # null: $MLFLOW_TRACKING_URI or sqlite:///mlruns/mlflow.db
  experiment: bldg-two-stage    # parent run and both child runs
  es_register_name: bldg-es
  ppo_register_name: bldg-ppo
  dpc_register_name: bldg-dpc
