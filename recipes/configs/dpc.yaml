# DPC: the shared policy MLP trained by backpropagation through the differentiable ROM rollout
# (recipes/dpc.py). From scratch by default; ES -> DPC (global then gradient local search):
#   python recipes/dpc.py init_policy=models:/bldg-es@champion
# What the policy observes (obs:, the paper's 108-vector by default): e.g. obs.zone_history=3 obs.forecast=perfect
# The defaults of every key (and what it means): recipes/configs/schema.py DPCRecipeConfig and the library
# sections it names (--help lists them all); below only what this recipe sets differently, and why.
defaults:
  - dpc_schema              # the dataclass schema (recipes/configs/schema.py DPCRecipeConfig): key names, types, defaults, ranges
  - _self_
output_dir: outputs/dpc     # each recipe its own folder; run folder: <output_dir>/<run_name>

dpc:
  warmup_steps: 10          # linear warm-up from lr/10 over the first 10 steps (plant_refine's warm-started rounds set 0)

train:
  eval_every: 10            # gradient steps between validations (16 validation days beside 10 x 128 training episodes)
  checkpoint_every: 20      # every other validation: gradient steps between checkpoints (policy, Adam, schedule, env generator, RNG, counters)

tracking:
  experiment: bldg-dpc      # this recipe's experiment
  register_name: bldg-dpc   # registered model name of the DPC policies (null: do not register)
