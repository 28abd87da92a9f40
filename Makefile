# The two commands of the README:  `make reproduce` (set up + main job)  and  `make test` (set up + tests).
PY ?= python3

.PHONY: install install-ipopt test reproduce data

install:
	$(PY) -m pip install -q -e ".[test]"

# real IPOPT for Pyomo's cyipopt interface (apt libamplsolver-dev + cyipopt-wheels + PyNumero build)
install-ipopt: install
	PYTHON=$(PY) bash ci/install_ipopt.sh

# TORCHRL_BLDG_REQUIRE_IPOPT=1: the ripopt-vs-IPOPT agreement test fails instead of skipping
test: install-ipopt
	TORCHRL_BLDG_REQUIRE_IPOPT=1 $(PY) -m pytest -q

data: install
	$(PY) -m torchrl_bldg.data.generate

# main job: stage-1 ES on the embedded default building (shipped Tampa data + ROM), tracked in MLflow
reproduce: install
	$(PY) recipes/es.py
