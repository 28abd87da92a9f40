# Closed-loop re-identification (recipes/plant_refine.py): run the policy on the EnergyPlus plant on
# July training days, add those days to the ROM's fit data, refit, fine-tune the policy on the new
# ROM (DPC, warm start), register it, and repeat. The August test days never enter a fit.
#   python recipes/plant_refine.py init_policy=models:/bldg-dpc@champion rounds=2
# The defaults of every key (and what it means): recipes/configs/schema.py RefineConfig (--help
# lists them all); below only what this recipe sets differently, and why.
defaults:
  - plant_refine_schema     # the dataclass schema (recipes/configs/schema.py RefineConfig): key names, types, defaults, ranges
  - _self_
output_dir: outputs/plant_refine  # each recipe its own folder: <output_dir>/<run_name>; round k in round<k>/ (data/: the round's dataset + ROM)
finetune:                   # overrides of dpc.yaml per round: a short fine-tuning of the round's (trained) policy: fewer steps, a smaller lr, no warm-up, 5 min
  - dpc.steps=200
  - dpc.lr=3e-4
  - dpc.lr_final=3e-5
  - dpc.warmup_steps=0
  - train.max_wall_time_s=300
