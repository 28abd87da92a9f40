# The two commands of the README:  `make reproduce` (set up + main job)  and  `make test` (set up + tests).
PY ?= python3

.PHONY: install test reproduce data

install:
	$(PY) -m pip install -q -e ".[test]"

test: install
	$(PY) -m pytest -q

data: install
	$(PY) -m torchrl_bldg.data.generate

# main job: stage-1 ES on the embedded default building (shipped Tampa data + ROM), tracked in MLflow
reproduce: install
	$(PY) recipes/es.py
