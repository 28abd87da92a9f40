# The paper's evaluation (PROBLEM.md §7, paper §V): python recipes/evaluate.py [key=value ...]
#   python recipes/evaluate.py "controllers=[models:/bldg-es@champion, mpc-rom, mpc-lin, rule-based, oracle]" plant=both
# A controller entry is one of: rule-based | mpc-rom | mpc-rom-of (offset-free: MPC-ROM + a per-zone
# disturbance estimate) | mpc-lin | oracle (shrinking horizon), each MPC entry also as <entry>-persistence /
# <entry>-noisy with that forecast mode fixed (table name "<NAME> (<mode>)"), a policy URI
# (models:/<name>@<alias>, models:/<name>/<version>, runs:/<id>/policy, a policy folder or an ES
# checkpoint), or NAME=<entry> to choose its table name, quoted in the list
# (e.g. 'controllers=["RL-PPO=runs:/<id>/policy",rule-based]').
#   "controllers=[mpc-rom, mpc-rom-of, mpc-rom-of-persistence, mpc-rom-of-noisy]" compares the forecast modes in one run
# Policies from bldg-es / bldg-ppo / bldg-dpc are named RL-ES / RL-PPO / RL-DPC.
# The defaults of every key (and what it means): recipes/configs/schema.py EvaluateConfig (--help
# lists them all); below only what this recipe sets differently, and why.
defaults:
  - evaluate_schema         # the dataclass schema (recipes/configs/schema.py EvaluateConfig): key names, types, defaults, ranges
  - _self_
output_dir: outputs/evaluate  # each recipe its own folder; run folder: <output_dir>/<run_name>

mpc:
  forecast_noise:           # the noisy mode's stationary AR(1) errors (one trajectory per day, each series and zone its own)
    T_out_std: 1.0          # K, added to T_out
    Q_rel_std: 0.2          # relative: Q * max(0, 1 + error), Q_solar and Q_int
    ar: 0.95                # AR coefficient per 5-min step (0.54 after an hour)
