# Stage 2: PPO on the default building (recipes/ppo.py), fine-tuning an ES policy or from scratch.
# python recipes/ppo.py init_policy=models:/bldg-es@champion ppo.actor_lr=5e-6
# What the policy observes (obs:, the paper's 108-vector by default): e.g. obs.zone_history=3 obs.forecast=perfect
# The defaults of every key (and what it means): recipes/configs/schema.py PPORecipeConfig and the library
# sections it names (--help lists them all); below only what this recipe sets differently, and why.
defaults:
  - ppo_schema              # the dataclass schema (recipes/configs/schema.py PPORecipeConfig): key names, types, defaults, ranges
  - _self_
output_dir: outputs/ppo     # each recipe its own folder; run folder: <output_dir>/<run_name>

train:
  eval_every: 2             # PPO batches between validations (a batch is ppo.num_envs = 64 days: 128 training days)
  checkpoint_every: 5       # PPO batches between checkpoints (actor-critic, optimizers, RNGs, counters; 320 training days)
  log_checkpoints: false    # an actor-critic checkpoint is 6 MB: the run folder keeps them, MLflow does not

tracking:
  experiment: bldg-ppo      # this recipe's experiment
  register_name: bldg-ppo   # registered model name of the PPO policies (null: do not register)
