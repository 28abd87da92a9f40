"""Dataset generation: runs controllers on the EnergyPlus plant (or the synthetic stand-in) and fits the ROM.

It sits above ``control/`` because it *runs* controllers (the rule-based baseline; the
excitation controller lives in ``energyplus/``) — see docs/DESIGN.md.

* :mod:`.generate` — ``python -m torchrl_bldg.generation.generate``: excitation + baseline
  EnergyPlus runs, the versioned dataset, the ROM fits and the fit report;
* :mod:`.synthetic` — a small synthetic building (dataset + stable ROM) for tests and
  benchmarks when the shipped assets are absent.
"""
