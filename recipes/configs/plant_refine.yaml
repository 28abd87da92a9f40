# Closed-loop re-identification (recipes/plant_refine.py): run the policy on the EnergyPlus plant on
# July training days, add those days to the ROM's fit data, refit, fine-tune the policy on the new
# ROM (DPC, warm start), register it, and repeat. The August test days never enter a fit.
#   python recipes/plant_refine.py init_policy=models:/bldg-dpc@champion rounds=2
defaults:
  - plant_refine_schema     # the dataclass schema (recipes/configs/schema.py RefineConfig): key names, types, ranges
  - _self_
seed: 0
run_name: null              # default: plant_refine-<date>-<time>-s<seed>
output_dir: outputs/plant_refine  # run folder: <output_dir>/<run_name>; round k in round<k>/ (data/: the round's dataset + ROM)
threads: 1
init_policy: models:/bldg-dpc@champion  # the policy that produces round 1's plant days
rounds: 2                   # plant days -> refit -> fine-tune, this many times
days: [[7, 3], [7, 8], [7, 11], [7, 15], [7, 19], [7, 22], [7, 25], [7, 30]]  # July training days, each without and with a DR event
dr_seed: 11                 # the DR events of those days
lead_days: 4                # days under the rule-based controller before each plant day
dataset: null               # the dataset (and its ROM) round 1 starts from (null: the shipped one)
refit_max_iter: 200         # Levenberg-Marquardt iterations of each output-error refit
num_workers: null           # plant days in parallel (null: one per CPU core)
finetune:                   # overrides of recipes/configs/dpc.yaml for each round's fine-tuning (warm start from the round's policy)
  - dpc.steps=200
  - dpc.lr=3e-4
  - dpc.lr_final=3e-5
  - dpc.warmup_steps=0
  - train.max_wall_time_s=300
tracking:
  enabled: true
  tracking_uri: null        # null: $MLFLOW_TRACKING_URI or sqlite:///mlruns/mlflow.db
  experiment: bldg-plant-refine   # the parent run; each round's fine-tuning is a child run
  register_name: bldg-dpc-refine  # each round's policy, tagged with its round
  register_alias: champion
