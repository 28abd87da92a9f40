# @package _global_
# The paper's settings for the two-stage recipe, for users with a cluster:
#   python recipes/two_stage.py preset=paper                                  # a local Ray cluster of 20 actors
#   python recipes/two_stage.py preset=paper "es.overrides=['backend.name=ray','backend.address=auto','backend.num_actors=20','es.episodes_per_member=1']"
# ES: a population of 683 (the paper's 683 workers), one training day per member, on the Ray
# backend for one hour of wall time (the paper: 20 nodes x 1 h); PPO: actor lr 5e-6 (alpha_2),
# 35 collector processes (the paper's node), for four hours. What it costs here: README, "Cluster preset".
preset: paper
local: ppo
budget:
  es_wall_time_s: 3600
  ppo_wall_time_s: 14400
es:
  generations: 1000000       # the wall time ends the stage
  population_size: 683
  overrides: [backend.name=ray, backend.num_actors=20, es.episodes_per_member=1]
ppo:
  total_env_steps: 1000000000  # the wall time ends the stage
  overrides: [ppo.actor_lr=5e-6, ppo.num_workers=35, ppo.num_envs=140]
