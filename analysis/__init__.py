"""Figures, report and README tables of the evaluation.

Everything here is read from an evaluation run folder (``recipes/evaluate.py``; layout in
:mod:`torchrl_bldg.evaluation.outputs`), from MLflow runs of the training recipes, and from
``benchmarks/results/*.json`` — never from hand-copied numbers.

* ``python -m analysis.figures --eval <eval_run_dir>``   → ``analysis/figures/*.png``
* ``python -m analysis.report --eval <eval_run_dir>``    → ``analysis/report.md``, ``analysis/results.json``
* ``python -m analysis.readme_tables [--check]``         → README blocks between generated markers
"""
