# Stage 1: OpenAI-ES on the default building (recipes/es.py). Override any key on the
# command line: python recipes/es.py es.population_size=256 train.generations=300
# Fine-tuning ablation (paper Fig. 2) as a sweep:
#   python recipes/es.py -m init_policy=models:/bldg-es@champion es.lr=5e-6,1e-5,1e-6 'run_name=ft-lr${es.lr}'
# What the policy observes (obs:, the paper's 108-vector by default): e.g. obs.zone_history=3 obs.forecast=perfect
# The defaults of every key (and what it means): recipes/configs/schema.py ESRecipeConfig and the library
# sections it names (--help lists them all); below only what this recipe sets differently, and why.
defaults:
  - es_schema               # the dataclass schema (recipes/configs/schema.py ESRecipeConfig): key names, types, defaults, ranges
  - _self_
output_dir: outputs/es      # each recipe its own folder; run folder: <output_dir>/<run_name>

policy:
  init_action: rule-based   # what moves ES (analysis/ablations.md): the box centre's flows break the 80 kW limit; center: the paper's start
  obs_norm: true            # what moves ES (analysis/ablations.md): a running normalizer (RLlib MeanStdFilter); false: the paper's fixed affine one only

es:
  population_size: 128      # this recipe's budget on a 2-core machine: 128 members x 2 days, ~1 s a generation (docs/RESULTS.md)
  episodes_per_member: 2    # the same budget (the library's 256 x 1; the paper: 683 x 1); CRN: both members of a pair share the days
  seed: ${seed}             # the run's seed (noise and training cases derive from it)

tracking:
  experiment: bldg-es       # this recipe's experiment
  register_name: bldg-es    # registered model name of the ES policies (null: do not register)
