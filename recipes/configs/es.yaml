# Stage 1: OpenAI-ES on the default building (recipes/es.py). Override any key on the
# command line: python recipes/es.py es.population_size=256 train.generations=300
defaults:
  - es_schema               # the dataclass schema (recipes/es.py ESRecipeConfig): key names, types, ranges
  - _self_
seed: 0
run_name: null              # default: es-<date>-<time>-s<seed>
output_dir: outputs/es      # run folder: <output_dir>/<run_name>
threads: 1                  # torch intra-op threads (1 is robust on a shared 2-core machine; null = torch default)
init_policy: null           # ES fine-tuning: models:/<name>@<alias>, runs:/<id>/policy, a policy dir or a checkpoint

task:
  name: building            # building (BuildingEnv on the shipped Tampa data) | tracking (synthetic, tests)
  dataset: null             # building dataset folder (default: the shipped one)
  init_noise_std: 0.0       # K, noise on the initial zone temperatures of training episodes
  rom_ensemble: null        # train over a ROM ensemble (one member per episode): dataset (its rom_ensemble.json) or a file
  episode_steps: 16         # tracking task only

policy:                     # the shared MLP [108, 256, 128, 128, 64, 64, 32, 16, 6], tanh (init_action, obs_norm: analysis/ablations.md)
  hidden: [256, 128, 128, 64, 64, 32, 16]
  init: normc               # RLlib ES init: unit-norm rows, output rows of norm output_std, zero biases
  output_std: 0.01
  init_action: rule-based   # the initial action (output bias): rule-based (its mean action on the validation days) | center (of the action box, the paper's)
  obs_norm: true            # a running observation normalizer (RLlib MeanStdFilter) before the first layer, set from every observation the population saw; false: the paper's fixed affine one only

es:
  population_size: 128      # members per generation (paper: 683 workers); ceil(P/2) antithetic pairs
  episodes_per_member: 2    # training days per member (shared by both members of a pair: CRN)
  sigma: 0.02               # perturbation scale
  lr: 0.01                  # Adam step size alpha_1 (fine-tuning ablation: 5e-6, 1e-5, 1e-6)
  l2_coeff: 0.005           # L2 weight decay (RLlib default)
  optimizer: adam           # adam (RLlib ES) | sgd (SGD with momentum, OpenAI-ES)
  momentum: 0.9             # sgd only
  adam_beta1: 0.9
  adam_beta2: 0.999
  adam_eps: 1.0e-8
  lr_schedule: constant     # constant | linear | cosine: decay from lr to lr_final x lr over schedule_generations
  lr_final: 0.1
  sigma_schedule: constant  # constant | linear | cosine: the same for sigma
  sigma_final: 0.5
  schedule_generations: 0   # generations a schedule spans; 0: train.generations
  perturbation: lowrank     # lowrank (rank-r factors per layer, fused vmap path) | dense (iid Gaussian)
  rank: 1
  fitness_shaping: centered_rank  # centered_rank (over the population) | pair_rank (signed ranks of the pair differences) | none
  seed: ${seed}             # noise and training cases derive from it (the run's seed)

train:
  generations: 300
  max_wall_time_s: null     # stop (with a checkpoint and the final policy) after this much wall time
  eval_every: 5             # generations between validations of the center policy
  checkpoint_every: 10      # generations between checkpoints (center, Adam state, RNG, counters)
  keep_checkpoints: 3
  log_checkpoints: true     # also log each checkpoint to MLflow
  env_steps_offset: null    # start the env-step axis here; null: where init_policy was saved (its meta env_steps; 0 from scratch), so the curves join (paper Fig. 2)
  snapshot_env_steps: null  # [N, ...]: save the policy to snapshots/steps<N>/ when this run's env steps reach N (analysis.compute_curve)

validation:                 # fixed training days, each without DR and with one DR event (dr_seed)
  days: [[7, 2], [7, 7], [7, 10], [7, 14], [7, 17], [7, 21], [7, 24], [7, 29]]
  dr_seed: 7
  n_cases: 16               # tracking task only

backend:
  name: local               # local | ray
  num_actors: 2
  address: null             # ray.init address of an existing cluster (e.g. auto); null: local cluster
  num_cpus_per_actor: 1
  runtime_env: null         # ray runtime_env when the package is not installed on the cluster nodes, e.g. {working_dir: .}

tracking:
  enabled: true
  tracking_uri: null        # null: $MLFLOW_TRACKING_URI or sqlite:///mlruns/mlflow.db
  experiment: bldg-es
  register_name: bldg-es    # registered model name (null: do not register)
  register_alias: champion  # moved to this run's version when its validation cost is the best so far
