"""The best policies of several training runs as evaluation controller entries, one per seed.

``python -m torchrl_bldg.harness.policies RL-PPO=outputs/two_stage/run-s{seed}/ppo --seeds 0 1 2``
(several ``LABEL=FOLDER`` arguments, ``{seed}`` where the seed goes; ``--with ENTRY ...`` appends
entries as they are, e.g. ``--with mpc-rom rule-based``) prints a Hydra list for
``recipes/evaluate.py controllers=...``::

    ["RL-PPO#s0=runs:/<run id>/policy_best","RL-PPO#s1=…",…,"ES→DPC#s2=runs:/<run id>/policy_best"]

Each entry names its learner and training seed (``<learner>#s<seed>``, the convention the
analysis splits on) and points at the run's best validated policy in MLflow (``runs:/<id>/…``,
the run id from the run folder's ``summary.json``), or at the run folder's ``policy_best/`` when
the run trained offline (an absolute path: any working directory reads it). A run folder that does
not exist, did not finish, or whose seed is not the one asked for, and an offline run whose
``policy_best/`` is gone, are errors (one line, exit 2): nothing is printed then.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from ..cli import ArgumentParser, run_main

SEED_SEP = "#s"


def seed_entry(label: str, run_dir: Path, seed: int) -> str:
    """``"<label>#s<seed>=<source>"`` of a finished run folder's best policy."""
    run_dir = Path(os.path.abspath(run_dir))
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run folder")
    p = run_dir / "summary.json"
    if not p.is_file():
        raise FileNotFoundError(f"{run_dir}: no summary.json (the run did not finish)")
    s = json.loads(p.read_text())
    if s.get("stopped") not in ("completed", "max_wall_time"):
        raise ValueError(f"{run_dir}: the run stopped as {s.get('stopped')!r}, not completed")
    cfg = (run_dir / "config.yaml").read_text()
    if f"\nseed: {seed}\n" not in f"\n{cfg}":
        raise ValueError(f"{run_dir}: its config.yaml is not a run of seed {seed}")
    if s.get("tracking_online") and s.get("mlflow_run_id"):
        return f"{label}{SEED_SEP}{seed}=runs:/{s['mlflow_run_id']}/policy_best"
    if not (best := run_dir / "policy_best").is_dir():
        raise FileNotFoundError(f"{best}: no such policy folder (the run trained offline and its policy_best/ is gone)")
    return f"{label}{SEED_SEP}{seed}={best}"


def main(argv: list[str] | None = None) -> int:
    ap = ArgumentParser(prog="python -m torchrl_bldg.harness.policies", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "runs",
        nargs="+",
        metavar="LABEL=FOLDER",
        help="a learner's name and its run folder, with {seed} where the seed goes",
    )
    ap.add_argument("--seeds", nargs="+", type=int, required=True)
    ap.add_argument(
        "--with",
        dest="extra",
        nargs="*",
        default=[],
        metavar="ENTRY",
        help="controller entries appended as they are (e.g. mpc-rom rule-based)",
    )
    a = ap.parse_args(argv)
    if len(set(a.seeds)) != len(a.seeds):
        raise ValueError(f"--seeds: a seed appears twice in {a.seeds}")
    entries = []
    for item in a.runs:
        label, sep, pattern = item.partition("=")
        if not sep or "{seed}" not in pattern:
            raise ValueError(f"{item!r}: expected LABEL=FOLDER with {{seed}} in FOLDER")
        entries += [seed_entry(label, Path(pattern.format(seed=s)), s) for s in a.seeds]
    entries += list(a.extra)
    print(json.dumps(entries, ensure_ascii=False).replace(", ", ","))
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
