# The two commands of the README:  `make reproduce` (set up + main job)  and  `make test` (set up + tests).
PY ?= python3

.PHONY: install test reproduce data

install:
	$(PY) -m pip install -q -e ".[test]"

test: install
	$(PY) -m pytest -q

data: install
	$(PY) -m torchrl_bldg.data.generate

reproduce: data
