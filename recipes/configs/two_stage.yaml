# Two-stage recipe (recipes/two_stage.py): ES (recipes/es.py) then PPO fine-tuning (recipes/ppo.py)
# from the ES champion read back from the registry. Default: <= 30 min for both stages together
# on a 2-core machine (one torch thread).
seed: 0
run_name: null              # default: two_stage-<date>-<time>-s<seed>
output_dir: outputs/two_stage   # parent folder; the stages run in <run>/es and <run>/ppo
threads: 1

budget:                     # wall-clock caps of the stages (s); each stage also stops at its own step budget below
  es_wall_time_s: 840       # 14 min cap for ES (the default ES plateaus after ~125 generations of 128 x 2)
  ppo_wall_time_s: 840      # 14 min cap for PPO (the issue's probe: 2.8M frames in 4 min on one quiet thread)

es:                         # the ES stage: recipes/configs/es.yaml plus these
  generations: 150          # past the ~125-generation plateau; the rest of the budget goes to PPO
  population_size: 128
  overrides: []             # any other key of es.yaml, e.g. ['es.sigma=0.03','es.episodes_per_member=4'] (quoted on the command line)

ppo:                        # the PPO stage: recipes/configs/ppo.yaml plus these
  init: run_best            # run_best: this run's best ES policy as registered (models:/bldg-es/<version>); champion: models:/bldg-es@champion
  total_env_steps: 5600000  # 2 x the probe's 2.8M frames (the split is not measured on a quiet machine, see README)
  overrides: []             # any other key of ppo.yaml, e.g. ['ppo.actor_lr=5e-6','model.init_std=0.05']

validation:                 # shared by both stages (the curves join on one protocol)
  days: [[7, 2], [7, 7], [7, 10], [7, 14], [7, 17], [7, 21], [7, 24], [7, 29]]
  dr_seed: 7

tracking:
  enabled: true
  tracking_uri: null        # null: $MLFLOW_TRACKING_URI or sqlite:///mlruns/mlflow.db
  experiment: bldg-two-stage    # parent run and both child runs
  es_register_name: bldg-es
  ppo_register_name: bldg-ppo
