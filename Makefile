# The two commands of the README:  `make reproduce` (set up + main job)  and  `make test` (set up + tests).
#
# Python: an active virtualenv ($VIRTUAL_ENV) is used as it is; otherwise the project
# virtualenv .venv is created (from $(PYTHON), default python3) and used, so a Debian/Ubuntu
# system python3 that refuses pip installs (PEP 668, "externally-managed-environment") works.
# `make PY=/path/to/python ...` uses that interpreter directly, no virtualenv.
# Dependencies install from the exact lock constraints.txt (pyproject.toml declares ranges).
PYTHON ?= python3
VENV ?= .venv
LOCK := constraints.txt
# the CPU build of torch pinned in the lock (+cpu) lives here; added when the host resolves
TORCH_INDEX ?= https://download.pytorch.org/whl/cpu
# the file Debian's libamplsolver-dev installs (system part of the IPOPT step)
ASL_HEADER ?= /usr/include/ampl-netlib-solvers/asl.h

ifdef VIRTUAL_ENV
PY ?= $(VIRTUAL_ENV)/bin/python
PY_ORIGIN := the active virtualenv $(VIRTUAL_ENV)
else
PY ?= $(VENV)/bin/python
PY_ORIGIN := the project virtualenv $(VENV)
endif
ifneq ($(origin PY),file)
PY_ORIGIN := PY=$(PY) as given
endif

.PHONY: check-vars venv install install-ipopt ipopt-prereq ipopt-or-ripopt test data reproduce reproduce-quick compute-curve compute-curve-runs rom-orders pretrained
.NOTPARALLEL:

# create .venv when it is the interpreter in use and does not exist yet; say which Python runs
venv:
	@if [ "$(PY)" = "$(VENV)/bin/python" ] && [ ! -x "$(VENV)/bin/python" ]; then \
	  command -v $(PYTHON) >/dev/null 2>&1 || { echo "make: $(PYTHON) not found; torchrl_bldg needs Python 3.11 (make PYTHON=/path/to/python3.11 ...)" >&2; exit 1; }; \
	  $(PYTHON) -c 'import sys; raise SystemExit(sys.version_info[:2] != (3, 11))' || { \
	    echo "make: torchrl_bldg needs Python 3.11 (pyproject.toml, constraints.txt); $(PYTHON) is $$($(PYTHON) -c 'import platform; print(platform.python_version())'). Install python3.11 and run: make PYTHON=python3.11 ..." >&2; exit 1; }; \
	  $(PYTHON) -c 'import venv, ensurepip' 2>/dev/null || { \
	    echo "make: '$(PYTHON) -m venv' is unavailable (no venv/ensurepip module). On Debian/Ubuntu install it: sudo apt-get install python3-venv  (or python3.11-venv), or activate a virtualenv of your own and rerun." >&2; exit 1; }; \
	  echo "make: creating the project virtualenv $(VENV) with $$(command -v $(PYTHON)) ($$($(PYTHON) -c 'import platform; print(platform.python_version())'))"; \
	  $(PYTHON) -m venv $(VENV) || { rm -rf $(VENV); echo "make: '$(PYTHON) -m venv $(VENV)' failed; on Debian/Ubuntu: sudo apt-get install python3-venv" >&2; exit 1; }; \
	  echo '*' > $(VENV)/.gitignore; \
	fi
	@[ -x "$(PY)" ] || command -v "$(PY)" >/dev/null 2>&1 || { echo "make: $(PY) not found" >&2; exit 1; }
	@echo "make: using Python $$($(PY) -c 'import sys; print(sys.executable)') ($$($(PY) -c 'import platform; print(platform.python_version())')) — $(PY_ORIGIN)"

define pip_install
EXTRA=""; if $(PY) -c 'import socket, sys; socket.getaddrinfo(sys.argv[1], 443)' $$(echo "$(TORCH_INDEX)" | sed -E 's#^[a-z]+://([^/:]+).*#\1#') >/dev/null 2>&1; then EXTRA="--extra-index-url $(TORCH_INDEX)"; fi; \
echo "$(PY) -m pip install -q -e \".[test,bench]\" -c $(LOCK) $$EXTRA"; \
$(PY) -m pip install -q -e ".[test,bench]" -c $(LOCK) $$EXTRA
endef

# into .venv: once, again when pyproject.toml or the lock change (stamp); any other Python: every time
ifeq ($(PY),$(VENV)/bin/python)
install: $(VENV)/.installed
$(VENV)/.installed: pyproject.toml $(LOCK) | venv
	@$(pip_install)
	@touch $@
else
install: venv
	@$(pip_install)
endif

# the system part of IPOPT (Debian libamplsolver-dev + cmake, g++, make) is there, or can be
# installed (root or sudo); otherwise name what is missing and how to install it.  $(1): ERROR|WARNING
define ipopt_prereq
missing=""; [ -f "$(ASL_HEADER)" ] || missing=" libamplsolver-dev"; \
for t in cmake g++ make; do command -v $$t >/dev/null 2>&1 || missing="$$missing $$t"; done; \
if [ -z "$$missing" ] || [ "$$(id -u)" = 0 ] || command -v sudo >/dev/null 2>&1; then :; else \
  echo "make: $(1): cannot install IPOPT: missing system package(s):$$missing (libamplsolver-dev is the AMPL solver library Pyomo's PyNumero builds against), and this user is neither root nor has sudo. Install as root (Debian/Ubuntu):  apt-get install --no-install-recommends$$missing  then rerun." >&2; \
  exit 1; fi
endef

ipopt-prereq:
	@$(call ipopt_prereq,ERROR)

# real IPOPT for Pyomo's cyipopt interface (apt libamplsolver-dev + cyipopt-wheels + PyNumero build)
install-ipopt: ipopt-prereq install
	PYTHON=$(PY) PIP_CONSTRAINT=$(CURDIR)/$(LOCK) bash ci/install_ipopt.sh

# `make reproduce`: the same IPOPT step, but a failure is a warning (MPC falls back to ripopt)
ipopt-or-ripopt:
	@if ( $(call ipopt_prereq,WARNING) ) && PYTHON=$(PY) PIP_CONSTRAINT=$(CURDIR)/$(LOCK) bash ci/install_ipopt.sh; then :; else \
	  echo "make: WARNING: IPOPT is not installed; MPC uses the ripopt solver (pyomo-ripopt) instead" >&2; fi

# ruff (format + lint, pyproject.toml [tool.ruff]) first: a few seconds; then the suite.
# TORCHRL_BLDG_REQUIRE_IPOPT=1: the ripopt-vs-IPOPT agreement test fails instead of skipping
test: install-ipopt
	$(PY) -m ruff format --check .
	$(PY) -m ruff check .
	TORCHRL_BLDG_REQUIRE_IPOPT=1 $(PY) -m pytest -q

# regenerate the package's shipped Tampa assets (dataset, ROM chosen on the plant among the first-order
# and the higher-order least-squares fits, its 16-member ensemble of the chosen order, fit report) from
# EnergyPlus; DATA_ARGS adds generator options, e.g. DATA_ARGS=--fit-only (refit the shipped traces only)
DATA_ARGS ?=
data: install
	$(PY) -m torchrl_bldg.generation.generate --shipped --ensemble 16 --higher-orders $(DATA_ARGS)

# main job on the embedded default building (shipped Tampa data + ROM), every stage tracked in MLflow,
# for each training seed of SEEDS (default one: 0; `make reproduce SEEDS="0 1 2"` for intervals over
# seeds): two-stage training (ES -> registry -> PPO, <= 30 min), ES -> DPC from that seed's ES policy,
# ES -> DPC over the shipped ROM ensemble (task.rom_ensemble=dataset), closed-loop re-identification
# (REFINE_ROUNDS rounds of recipes/plant_refine.py from the ES -> DPC policy: its July training days on
# the plant -> refit -> DPC fine-tuning). Once, from the first seed: Fig. 2's ES fine-tuning ablation
# (es.lr of ESFT_LRS: 5e-6, 1e-5, 1e-6, ESFT_BUDGET_S s each) and the PPO-from-scratch sweep of Fig. 3
# (SCRATCH_ENVS envs per batch, SCRATCH_BUDGET_S s each). Then the evaluation of every seed's best
# policies (python -m torchrl_bldg.harness.policies: <learner>#s<seed> entries) and of the classical
# controllers on the ROM and on the EnergyPlus plant, then figures, analysis/report.md and the README
# tables. Each seed's re-identified policies are also evaluated on the ROM of their own round (plant=rom,
# env.dataset=<round k>/data; run <run>-own-refit<k>-s<seed>, listed in <run>-own-rom.txt): the report
# divides their plant cost by that ROM cost (analysis.report --own-rom), not by the shipped ROM's.
# With the last re-identification round's ROM of the first seed (its round<k>/data), the MPCs of
# REFIT_MPC run on the EnergyPlus plant too (rows "MPC-ROM (refit k)"; add mpc-rom-of for "MPC-ROM-OF (refit
# k)": on the Tampa round-1 ROM its NLP hit IPOPT's 500-iteration cap at 67 daytime steps of the first
# test day, hours per day, so it is not in the default). SLOW_CONTROLLERS (MPC-LIN ~60 s per day, the
# oracle, the offset-free MPC with perfect and persistence forecasts) need no training: their evaluation on $(SLOW_PLANT) runs in the background
# from the start, on one worker, while training uses one torch thread; analysis.merge_eval joins the
# two evaluation runs (same cases). A failure of either stops the job (the other is stopped too) with
# a non-zero exit status; the background run's status is checked after every training stage, so its
# failure stops the job early. SEED_JOBS=2 trains two seeds at once (each seed's four stages in order,
# in its own background job with the log <run>-train-s<seed>.log; the ablations, which need the first
# seed's ES policy, are one more job in that queue, log <run>-ablations.log; the evaluation waits for
# every job; a failed job stops the job and the others). Stages are wall-time capped, so seeds
# trained side by side on few cores take fewer steps in a capped stage; each run's summary records them.
# A stopped job resumes under its name: `make reproduce RUN=<the run> SEEDS=...` keeps every training run
# that finished (its summary.json says completed or max_wall_time), resumes a cut one from its checkpoints
# (--resume) and reruns an evaluation that has no finished results.json (force=true).
RUN := reproduce-$(shell date +%Y%m%d-%H%M%S)
SEEDS ?= 0
REFINE_ROUNDS ?= 1
CLASSICAL ?= mpc-rom rule-based
SLOW_CONTROLLERS ?= [mpc-lin,oracle,mpc-rom-of,mpc-rom-of-persistence]
REFIT_MPC ?= mpc-rom
SLOW_PLANT ?= both
SCRATCH_ENVS ?= 1,8,64,512
ESFT_LRS ?= 5e-6 1e-5 1e-6
# seeds trained at once (each its own process; 1 = one after another in the foreground); POLL_S: s between checks
SEED_JOBS ?= 1
POLL_S ?= 5
SCRATCH_BUDGET_S ?= 75
ESFT_BUDGET_S ?= 120
EVAL := outputs/evaluate
# each learner's run folder, {seed} where the seed goes (torchrl_bldg.harness.policies)
LEARNERS = 'RL-PPO=outputs/two_stage/$(P_RUN)-s{seed}/ppo' 'RL-ES=outputs/two_stage/$(P_RUN)-s{seed}/es' \
  'ES→DPC=outputs/dpc/$(P_RUN)-dpc-s{seed}' 'ES→DPC (ensemble)=outputs/dpc/$(P_RUN)-dpcens-s{seed}' \
  $(foreach r,$(shell seq 1 $(REFINE_ROUNDS)),'ES→DPC (refit $(r))=outputs/plant_refine/$(P_RUN)-refine-s{seed}/round$(r)/dpc')
# the pipeline of both presets; P_RUN (run-name prefix), P_ES_PPO (two-stage args), P_DPC (DPC
# args), P_REFINE (re-identification args), P_ESFT (ES fine-tuning args), P_SCRATCH (sweep args)
# and P_EVAL (evaluation args) are set per target
define pipeline
@mkdir -p $(EVAL)
@set -e; log=$(EVAL)/$(P_RUN)-slow.log; slow=; slow_rc=; seeds_bg=; first=$(firstword $(SEEDS)); \
trained() { grep -Eqs '"stopped": "(completed|max_wall_time)"' $$1/summary.json; }; \
evaluated() { grep -qs '"wall_time_s"' $(EVAL)/$$1/results.json; }; \
train() { local d=$$1 script=$$2; shift 2; \
  if trained $$d; then echo "make: $$d finished, kept"; \
  elif [ -f $$d/config.yaml ]; then echo "make: $$d was cut, resuming it"; $(PY) $$script --resume $$d "$$@"; \
  else $(PY) $$script "$$@"; fi; }; \
evaluate() { local n=$$1; shift; \
  if evaluated $$n; then echo "make: $(EVAL)/$$n finished, kept"; \
  else $(PY) recipes/evaluate.py "$$@" run_name=$$n force=true; fi; }; \
if evaluated $(P_RUN)-slow; then echo "make: $(EVAL)/$(P_RUN)-slow finished, kept"; slow_rc=0; else \
  echo "make: evaluating $(SLOW_CONTROLLERS) on plant=$(SLOW_PLANT) in the background (one worker), log $$log"; \
  $(PY) recipes/evaluate.py --no-progress run_name=$(P_RUN)-slow force=true plant=$(SLOW_PLANT) "controllers=$(SLOW_CONTROLLERS)" backend.num_workers=1 $(P_EVAL) >> $$log 2>&1 & slow=$$!; fi; \
stop_seeds() { local e; for e in $$seeds_bg; do pkill -TERM -P $${e#*:} 2>/dev/null || true; kill $${e#*:} 2>/dev/null || true; done; }; \
trap 'stop_seeds; [ -z "$$slow" ] || kill $$slow 2>/dev/null || true' EXIT; \
slow_status() { \
  if [ -z "$$slow_rc" ] && { [ "$$1" = wait ] || ! kill -0 $$slow 2>/dev/null; }; then wait $$slow && slow_rc=0 || slow_rc=$$?; fi; \
  if [ -n "$$slow_rc" ] && [ "$$slow_rc" != 0 ]; then tail -n 30 $$log >&2; echo "make: the evaluation of $(SLOW_CONTROLLERS) failed (exit $$slow_rc), log $$log" >&2; exit $$slow_rc; fi; \
}; \
seed_stages() { local s=$$1 check=$$2 es=outputs/two_stage/$(P_RUN)-s$$1/es/policy_best; \
  train outputs/two_stage/$(P_RUN)-s$$s recipes/two_stage.py --no-progress seed=$$s run_name=$(P_RUN)-s$$s local=ppo $(P_ES_PPO); $$check; \
  train outputs/dpc/$(P_RUN)-dpc-s$$s recipes/dpc.py --no-progress seed=$$s run_name=$(P_RUN)-dpc-s$$s init_policy=$$es $(P_DPC); $$check; \
  train outputs/dpc/$(P_RUN)-dpcens-s$$s recipes/dpc.py --no-progress seed=$$s run_name=$(P_RUN)-dpcens-s$$s init_policy=$$es task.rom_ensemble=dataset $(P_DPC); $$check; \
  train outputs/plant_refine/$(P_RUN)-refine-s$$s recipes/plant_refine.py --no-progress seed=$$s run_name=$(P_RUN)-refine-s$$s init_policy=outputs/dpc/$(P_RUN)-dpc-s$$s/policy_best rounds=$(REFINE_ROUNDS) num_workers=1 $(P_REFINE); $$check; \
}; \
job_log() { if [ $$1 = ablations ]; then echo $(EVAL)/$(P_RUN)-ablations.log; else echo $(EVAL)/$(P_RUN)-train-s$$1.log; fi; }; \
job_what() { if [ $$1 = ablations ]; then echo "the ablations"; else echo "seed $$1"; fi; }; \
seeds_check() { local e s p rc; for e in $$seeds_bg; do s=$${e%%:*}; p=$${e#*:}; kill -0 $$p 2>/dev/null && continue; \
  if wait $$p; then echo "make: $$(job_what $$s) trained"; seeds_bg=$$(echo " $$seeds_bg " | sed "s/ $$e / /; s/^ *//; s/ *$$//"); \
  else rc=$$?; tail -n 30 $$(job_log $$s) >&2; echo "make: the training of $$(job_what $$s) failed (exit $$rc), log $$(job_log $$s)" >&2; exit $$rc; fi; done; }; \
n_bg() { set -- $$seeds_bg; echo $$#; }; \
in_bg() { case " $$seeds_bg " in *" $$1:"*) return 0;; esac; return 1; }; \
ablations() { local es=outputs/two_stage/$(P_RUN)-s$$first/es/policy_best lr n; \
  for lr in $(ESFT_LRS); do \
    train outputs/es/$(P_RUN)-esft$$lr recipes/es.py --no-progress es.lr=$$lr seed=$$first init_policy=$$es run_name=$(P_RUN)-esft$$lr train.max_wall_time_s=$(ESFT_BUDGET_S) tracking.register_name=null $(P_ESFT); $$1; done; \
  for n in $$(echo $(SCRATCH_ENVS) | tr , ' '); do \
    train outputs/ppo/$(P_RUN)-scratch$$n recipes/ppo.py --no-progress ppo.num_envs=$$n seed=$$first run_name=$(P_RUN)-scratch$$n tracking.register_name=null $(P_SCRATCH); $$1; done; }; \
set -x; \
for s in $(SEEDS); do \
  if [ $(SEED_JOBS) -le 1 ]; then seed_stages $$s slow_status; continue; fi; \
  { set +x; } 2>/dev/null; while [ $$(n_bg) -ge $(SEED_JOBS) ]; do sleep $(POLL_S); seeds_check; slow_status; done; \
  echo "make: training seed $$s in the background, log $$(job_log $$s)"; \
  ( set -ex; seed_stages $$s : ) >> $$(job_log $$s) 2>&1 & seeds_bg="$$seeds_bg $$s:$$!"; \
  set -x; \
done; \
if [ $(SEED_JOBS) -le 1 ]; then ablations slow_status; else \
  { set +x; } 2>/dev/null; while [ $$(n_bg) -ge $(SEED_JOBS) ] || in_bg $$first; do sleep $(POLL_S); seeds_check; slow_status; done; \
  echo "make: running the ablations in the background, log $$(job_log ablations)"; \
  ( set -ex; ablations : ) >> $$(job_log ablations) 2>&1 & seeds_bg="$$seeds_bg ablations:$$!"; fi; \
{ set +x; } 2>/dev/null; while [ $$(n_bg) -gt 0 ]; do sleep $(POLL_S); seeds_check; slow_status; done; set -x; \
controllers=$$($(PY) -m torchrl_bldg.harness.policies $(LEARNERS) --seeds $(SEEDS) --with $(CLASSICAL)); \
evaluate $(P_RUN) plant=both "controllers=$$controllers" $(P_EVAL); \
refit=; ctl=; for k in $(REFIT_MPC); do n=$$(echo $$k | tr a-z A-Z); ctl="$$ctl$${ctl:+,}\"$$n (refit $(REFINE_ROUNDS))=$$k\""; done; \
if [ $(REFINE_ROUNDS) -gt 0 ] && [ -n "$$ctl" ]; then refit=$(EVAL)/$(P_RUN)-refit; \
  evaluate $(P_RUN)-refit --no-progress plant=energyplus env.dataset=outputs/plant_refine/$(P_RUN)-refine-s$$first/round$(REFINE_ROUNDS)/data "controllers=[$$ctl]" $(P_EVAL); fi; \
own=; for s in $(SEEDS); do for k in $$(seq 1 $(REFINE_ROUNDS)); do d=outputs/plant_refine/$(P_RUN)-refine-s$$s/round$$k; \
  evaluate $(P_RUN)-own-refit$$k-s$$s --no-progress plant=rom env.dataset=$$d/data "controllers=[\"ES→DPC (refit $$k)#s$$s=$$d/dpc/policy_best\"]" backend.num_workers=1 $(P_EVAL); \
  own="$$own $(EVAL)/$(P_RUN)-own-refit$$k-s$$s"; done; done; echo "$$own" > $(EVAL)/$(P_RUN)-own-rom.txt; \
{ set +x; } 2>/dev/null; if [ -n "$$slow" ]; then echo "make: waiting for the background evaluation ($$log)"; slow_status wait; tail -n 2 $$log; fi; \
trap - EXIT; set -x; \
$(PY) -m analysis.merge_eval $(EVAL)/$(P_RUN) $(EVAL)/$(P_RUN)-slow $$refit --out $(EVAL)/$(P_RUN)-all
endef

reproduce: P_RUN = $(RUN)
reproduce: P_DPC = train.max_wall_time_s=900
reproduce: P_REFINE = "days=[[7,3],[7,11],[7,19],[7,25]]"
reproduce: P_SCRATCH = ppo.actor_lr=3e-4 train.total_env_steps=100000000 train.max_wall_time_s=$(SCRATCH_BUDGET_S) train.eval_every_env_steps=4608
reproduce: check-vars install ipopt-or-ripopt
	$(pipeline)
	$(PY) -m analysis.report --eval $(EVAL)/$(RUN)-all --own-rom $$(cat $(EVAL)/$(RUN)-own-rom.txt)
	$(PY) -m analysis.training --two-stage outputs/two_stage/$(RUN)-s$(firstword $(SEEDS)) --dpc outputs/dpc/$(RUN)-dpc-s$(firstword $(SEEDS)) outputs/dpc/$(RUN)-dpcens-s$(firstword $(SEEDS))
	$(PY) -m analysis.readme_tables

# the same pipeline and report layout on reduced sizes (a few minutes): tiny ES/PPO/DPC budgets,
# a 2-point scratch sweep, one test day (with and without its DR event), MPC re-solved every 6
# steps, the oracle every 96. Numbers are NOT results; the report goes to the run folder.
reproduce-quick: P_RUN = quick-$(RUN)
reproduce-quick: P_ES_PPO = es.generations=4 es.population_size=16 budget.es_wall_time_s=60 ppo.total_env_steps=6912 "ppo.overrides=['ppo.num_envs=8','ppo.minibatch_size=512','ppo.value_warmup_batches=1']" budget.ppo_wall_time_s=60
reproduce-quick: P_DPC = dpc.steps=3 dpc.episodes_per_step=8 "validation.days=[[7,2]]"
reproduce-quick: P_REFINE = "days=[[7,11]]" lead_days=1 refit_max_iter=3 "finetune=['dpc.steps=2','dpc.episodes_per_step=8','validation.days=[[7,2]]']"
reproduce-quick: P_ESFT = train.generations=2 es.population_size=16
reproduce-quick: P_SCRATCH = train.total_env_steps=2304 ppo.steps_per_env=288 ppo.minibatch_size=512 ppo.value_warmup_batches=1 "validation.days=[[7,2]]"
reproduce-quick: P_EVAL = "cases.days=[[8,2]]" mpc.resolve_every=6 mpc.oracle_resolve_every=96 energyplus.lead_days=1
reproduce-quick: SCRATCH_ENVS = 2,8
reproduce-quick: check-vars install ipopt-or-ripopt
	$(pipeline)
	$(PY) -m analysis.report --eval $(EVAL)/quick-$(RUN)-all --own-rom $$(cat $(EVAL)/quick-$(RUN)-own-rom.txt) --out $(EVAL)/quick-$(RUN)-all/analysis

# quality vs compute (analysis.compute_curve): for each seed of CURVE_SEEDS and learner of CURVE_LEARNERS
# one run of max(CURVE_FRACTIONS) x the default budget of its stage, the policy saved at each fraction
# (train.snapshot_env_steps); then every snapshot on the test protocol on the ROM -> analysis/compute_curve.json,
# the figure and the report's table. Default budgets (1x): ES 150 generations of 128 x 2 days (11,059,200 env
# steps); PPO 5.6 M frames (the two-stage PPO stage); DPC 400 steps of 128 days (14,745,600). Learners: es
# (RL-ES), ppo (ES->PPO, warm start from the es run's 1x snapshot, so es runs first), ppo-lr5e-6 (the same at
# the paper's actor lr), dpc (ES->DPC, the same warm start), scratch (PPO from scratch, actor lr 3e-4),
# es683 (ES at the paper's population 683, the same env-step budget). Runs in $(CURVE)/<learner>-s<seed>,
# MLflow experiment bldg-curve, nothing registered. Cost on a quiet 2-core machine at 4x, one seed: es ~15 min,
# ppo and scratch ~55 min each, dpc ~50 min, es683 ~10 min: about 4 h per seed, so run it once (the
# runs of one seed and learner are independent make calls: CURVE_LEARNERS=... CURVE_SEEDS=...). A run that
# completed is kept; one that was cut (its checkpoints/, no completed summary) is resumed (--resume).
CURVE_RUN ?= curve
CURVE := outputs/curve/$(CURVE_RUN)
CURVE_SEEDS ?= 0 1 2
CURVE_FRACTIONS ?= 0.25 0.5 1 2 4
CURVE_LEARNERS ?= es ppo dpc scratch es683 ppo-lr5e-6
CURVE_ARGS = --no-progress output_dir=$(CURVE) tracking.experiment=bldg-curve tracking.register_name=null
curve_max = $(shell echo "$(CURVE_FRACTIONS)" | tr ' ' '\n' | sort -g | tail -n 1)
curve_snaps = "train.snapshot_env_steps=[$(shell echo "$(CURVE_FRACTIONS)" | awk -v u=$(1) '{for(i=1;i<=NF;i++) printf "%s%d", (i>1?",":""), $$i*u}')]"
curve_int = $(shell awk 'BEGIN{x=$(1); printf "%d", (x==int(x))?x:int(x)+1}')

compute-curve-runs: check-vars install
	@set -e; set -x; for s in $(CURVE_SEEDS); do for l in $(CURVE_LEARNERS); do \
	  init=$(CURVE)/es-s$$s/snapshots/steps11059200; d=$(CURVE)/$$l-s$$s; res=; \
	  if grep -qs '"stopped": "completed"' $$d/summary.json; then echo "make: $$d completed, kept"; continue; fi; \
	  if [ -d $$d/checkpoints ]; then res="--resume $$d"; fi; \
	  case $$l in \
	    es) $(PY) recipes/es.py $$res $(CURVE_ARGS) seed=$$s run_name=es-s$$s train.generations=$(call curve_int,150*$(curve_max)) $(call curve_snaps,11059200) ;; \
	    es683) $(PY) recipes/es.py $$res $(CURVE_ARGS) seed=$$s run_name=es683-s$$s es.population_size=683 train.generations=$(call curve_int,150*128*$(curve_max)/683) $(call curve_snaps,11059200) ;; \
	    ppo) $(PY) recipes/ppo.py $$res $(CURVE_ARGS) seed=$$s run_name=ppo-s$$s init_policy=$$init train.total_env_steps=$(call curve_int,5600000*$(curve_max)) train.eval_every_env_steps=368640 $(call curve_snaps,5600000) ;; \
	    ppo-lr5e-6) $(PY) recipes/ppo.py $$res $(CURVE_ARGS) seed=$$s run_name=ppo-lr5e-6-s$$s init_policy=$$init ppo.actor_lr=5e-6 train.total_env_steps=$(call curve_int,5600000*$(curve_max)) train.eval_every_env_steps=368640 $(call curve_snaps,5600000) ;; \
	    dpc) $(PY) recipes/dpc.py $$res $(CURVE_ARGS) seed=$$s run_name=dpc-s$$s init_policy=$$init dpc.steps=$(call curve_int,400*$(curve_max)) $(call curve_snaps,14745600) ;; \
	    scratch) $(PY) recipes/ppo.py $$res $(CURVE_ARGS) seed=$$s run_name=scratch-s$$s ppo.actor_lr=3e-4 train.total_env_steps=$(call curve_int,5600000*$(curve_max)) train.eval_every_env_steps=368640 $(call curve_snaps,5600000) ;; \
	    *) echo "make: unknown CURVE_LEARNERS entry $$l (es es683 ppo ppo-lr5e-6 dpc scratch)" >&2; exit 2 ;; \
	  esac; done; done

compute-curve: compute-curve-runs
	$(PY) -m analysis.compute_curve $(CURVE)
	$(PY) -m analysis.report --eval "$$($(PY) -c "import json; print(json.load(open('analysis/results.json'))['source']['eval_dir'])")"

# which ROM structure controls the plant (analysis/rom_orders.py): each order's MPC-ROM on the plant over
# the closed-loop selection cases (July training days; writes the fitted ROMs and a dataset folder per
# order to outputs/rom_orders/), then on the test days of Table III the MPC-ROM of each ORDERS_MPC fit
# (rows "MPC-ROM (ls)": the first-order least-squares ROM of the ROM criterion, "MPC-ROM (ls N,N)");
# analysis.merge_eval joins the rows to ORDERS_BASE (the committed evaluation) as ORDERS_OUT, and the
# report (its committed command, on ORDERS_OUT) and the README are regenerated. On 2 cores: about 4 min
# (structures) + about 3 min per MPC-ROM row.
ORDERS_MPC ?= ls ls-2-2
ORDERS_BASE ?= $(EVAL)/reproduce-20261222-ls33-all
ORDERS_OUT ?= $(EVAL)/reproduce-20261222-ls33-final
rom-orders: check-vars install ipopt-or-ripopt
	@set -e; set -x; name() { echo "$$1" | sed 's/-/ /; s/-/,/'; }; \
	$(PY) -m analysis.rom_orders --workers 2; \
	runs=; for r in $(ORDERS_MPC); do runs="$$runs $(EVAL)/orders-$$r"; \
	  $(PY) recipes/evaluate.py --no-progress force=true run_name=orders-$$r plant=energyplus "controllers=[\"MPC-ROM ($$(name $$r))=mpc-rom\"]" mpc.rom=outputs/rom_orders/$$r.json backend.num_workers=2; done; \
	$(PY) -m analysis.merge_eval --force $(ORDERS_BASE) $$runs --out $(ORDERS_OUT); \
	cmd=$$(sed -n 3p analysis/report.md | sed 's/^Generated by `\([^`]*\)`.*/\1/' | sed 's#--eval [^ ]*#--eval $(ORDERS_OUT)#'); \
	$(PY) $${cmd#python }; \
	$(PY) -m analysis.readme_tables

# the pretrained policies shipped in the package (torchrl_bldg/data/assets/tampa/pretrained/, manifest.json):
# the default ES -> DPC and ES -> PPO of the shipped building (two_stage.py, seed 0, its default budgets
# with the wall-time caps raised to 1 h so that the step budgets end the stages on a loaded machine),
# then each best policy is packaged with its dataset and ROM digests and its reference cost on one test
# day (python -m torchrl_bldg.harness.pretrained refresh); tests/test_pretrained.py checks them
PRETRAINED_RUN ?= pretrained-$(shell date +%Y%m%d-%H%M%S)
PRETRAINED_ARGS = seed=0 budget.es_wall_time_s=3600
pretrained: check-vars install
	@set -e; for l in dpc ppo; do \
	  args="local=$$l $(PRETRAINED_ARGS) budget.$${l}_wall_time_s=3600"; \
	  $(PY) recipes/two_stage.py --no-progress run_name=$(PRETRAINED_RUN)-$$l $$args; \
	  $(PY) -m torchrl_bldg.harness.pretrained refresh --name es-$$l \
	    --from outputs/two_stage/$(PRETRAINED_RUN)-$$l/$$l/policy_best --command "python recipes/two_stage.py $$args"; \
	done; $(PY) -m torchrl_bldg.harness.pretrained list

# every variable of the targets above, checked before anything starts: `make check-vars`, the first
# prerequisite of reproduce, reproduce-quick, compute-curve-runs and rom-orders, prints one line
# `make: VAR=value: …` for each bad value and exits 2 (before any install, training or evaluation)
CURVE_KNOWN := es es683 ppo ppo-lr5e-6 dpc scratch
CHECKED_VARS := RUN CURVE_RUN PRETRAINED_RUN SEEDS CURVE_SEEDS SEED_JOBS REFINE_ROUNDS POLL_S SCRATCH_BUDGET_S ESFT_BUDGET_S \
  SCRATCH_ENVS ESFT_LRS CURVE_FRACTIONS SLOW_PLANT CLASSICAL REFIT_MPC ORDERS_MPC CURVE_LEARNERS
# a make value as one single-quoted shell word (any character but a newline kept as it is)
shq = '$(subst ','\'',$(1))'

check-vars:
	@set -f; bad=0; $(foreach v,$(CHECKED_VARS),$(v)=$(call shq,$($(v)));) \
	say() { printf 'make: %s=%s: %s\n' "$$1" "$$2" "$$3" >&2; bad=2; }; \
	is_name() { case "$$1" in ""|[!A-Za-z0-9]*|*[!A-Za-z0-9._-]*) return 1;; esac; }; \
	is_uint() { case "$$1" in ""|*[!0-9]*) return 1;; esac; }; \
	is_pos_int() { is_uint "$$1" || return 1; case "$$1" in *[1-9]*) return 0;; esac; return 1; }; \
	is_pos_num() { V="$$1" awk 'BEGIN { x = ENVIRON["V"]; exit !(x ~ /^([0-9]+[.]?[0-9]*|[.][0-9]+)([eE][-+]?[0-9]+)?$$/ && x + 0 > 0) }'; }; \
	is_int_csv() { case "$$1" in ""|,*|*,|*,,*|*[!0-9,]*) return 1;; esac; for w in $$(echo "$$1" | tr , ' '); do is_pos_int "$$w" || return 1; done; }; \
	each() { f=$$1; shift; for w in "$$@"; do $$f "$$w" || return 1; done; }; \
	some() { [ $$# -gt 1 ] && each "$$@"; }; \
	value() { eval "x=\$$$$1"; }; \
	for v in RUN CURVE_RUN PRETRAINED_RUN; do value $$v; is_name "$$x" || say $$v "$$x" "not a run name: letters, digits, '.', '_' and '-', starting with a letter or digit (it names the folders outputs/<stage>/<run>…)"; done; \
	for v in SEEDS CURVE_SEEDS; do value $$v; if ! some is_uint $$x; then say $$v "$$x" "expected training seeds: integers >= 0 separated by spaces (e.g. \"0 1 2\")"; \
	  else d=$$(printf '%s\n' $$x | sort | uniq -d | head -n 1); [ -z "$$d" ] || say $$v "$$x" "seed $$d appears twice"; fi; done; \
	for v in SEED_JOBS REFINE_ROUNDS; do value $$v; is_pos_int "$$x" || say $$v "$$x" "expected a positive integer"; done; \
	for v in POLL_S SCRATCH_BUDGET_S ESFT_BUDGET_S; do value $$v; is_pos_num "$$x" || say $$v "$$x" "expected a positive number of seconds"; done; \
	is_int_csv "$$SCRATCH_ENVS" || say SCRATCH_ENVS "$$SCRATCH_ENVS" "expected positive integers separated by commas (envs per batch, e.g. 1,8,64)"; \
	some is_pos_num $$ESFT_LRS || say ESFT_LRS "$$ESFT_LRS" "expected positive numbers separated by spaces (ES learning rates, e.g. \"5e-6 1e-5\")"; \
	some is_pos_num $$CURVE_FRACTIONS || say CURVE_FRACTIONS "$$CURVE_FRACTIONS" "expected positive numbers separated by spaces (fractions of the default budget, e.g. \"0.5 1 2\")"; \
	case "$$SLOW_PLANT" in rom|energyplus|both) ;; *) say SLOW_PLANT "$$SLOW_PLANT" "expected one of rom, energyplus, both";; esac; \
	for v in CLASSICAL REFIT_MPC; do value $$v; each is_name $$x || say $$v "$$x" "expected names separated by spaces (letters, digits, '.', '_', '-')"; done; \
	some is_name $$ORDERS_MPC || say ORDERS_MPC "$$ORDERS_MPC" "expected names separated by spaces (letters, digits, '.', '_', '-'), at least one"; \
	[ -n "$$CURVE_LEARNERS" ] || say CURVE_LEARNERS "" "expected some of $(CURVE_KNOWN)"; \
	for w in $$CURVE_LEARNERS; do case " $(CURVE_KNOWN) " in *" $$w "*) ;; *) say CURVE_LEARNERS "$$CURVE_LEARNERS" "$$w is not a learner: expected some of $(CURVE_KNOWN)"; break;; esac; done; \
	exit $$bad
