"""The bookkeeping of ``recipes/evaluate.py``'s run folder: replacing one (``force``), resuming one
(``--resume``: a finished evaluation is kept, a cut one runs again), checking that a pretrained
policy belongs to the evaluated building and recording the observation a policy reads."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .config import ConfigError, as_dict
from .resume import frozen_change, saved_config

#: config keys (prefixes) a resumed evaluation may change; the others fix its results
MUTABLE_ON_RESUME = ("backend.", "tracking.", "threads", "force", "run_name", "output_dir")


def check_pretrained(records: dict[str, dict[str, Any]], dataset) -> None:
    """Refuse (ConfigError) a ``pretrained:`` controller trained on another dataset or ROM than ``dataset``."""
    from ..data.pretrained import PREFIX, pretrained_folder

    for source in (r["uri"] for r in records.values() if "pretrained" in r):
        try:
            pretrained_folder(source.removeprefix(PREFIX), dataset)
        except ValueError as e:
            raise ConfigError(f"controllers: {e}") from None


def obs_record(policy: Any) -> dict[str, Any]:
    """``{"obs": fields}`` of a policy that reads another observation than the paper's (its record in
    controllers.json: the env it is evaluated in), else ``{}``."""
    spec = getattr(policy, "obs_spec", None)
    return {"obs": spec.as_dict()} if spec is not None and not spec.is_default else {}


def check_run_folder(out: Path, force: bool) -> None:
    """Refuse (ConfigError) an existing non-empty run folder ``out`` unless ``force`` and it is an
    evaluation folder holding only what an evaluation writes (:func:`.outputs.replace_refusal`)."""
    from ..evaluation.outputs import replace_refusal

    if not out.exists() and not out.is_symlink():
        return
    if out.is_symlink() or not out.is_dir():
        raise ConfigError(f"run folder {out} exists and is not a folder: choose another run_name")
    if not any(out.iterdir()):
        return
    if not force:
        raise ConfigError(f"run folder {out} exists and is not empty: another run_name, or force=true to replace it")
    why = replace_refusal(out)
    if why:
        raise ConfigError(
            f"run folder {out} {why}: force=true replaces only an evaluation folder; choose another run_name"
        )


def finished(out: Path) -> dict[str, Any] | None:
    """``results.json`` of a finished evaluation in ``out`` (it records the wall time last), else None."""
    try:
        res = json.loads((out / "results.json").read_text())
    except (OSError, ValueError):
        return None
    return res if isinstance(res, dict) and "wall_time_s" in res else None


def resume(cfg: Any, folder: Path) -> dict[str, Any] | None:
    """``--resume folder``: point ``cfg`` (the folder's saved config + the overrides) at ``folder``.
    Finished: say so and return its summary (nothing changes). Cut: None, the evaluation runs again
    there from the start (an evaluation keeps no partial results)."""
    from ..evaluation.outputs import is_evaluation_folder

    if not is_evaluation_folder(folder):
        raise ConfigError(f"--resume {folder}: not an evaluation folder of recipes/evaluate.py (no controllers.json)")
    if (change := frozen_change(saved_config(folder), as_dict(cfg), MUTABLE_ON_RESUME)) is not None:
        key, was, now = change
        raise ConfigError(
            f"--resume: {key} cannot change in a resumed evaluation (was {was!r}, now {now!r}): it changes the "
            "results; evaluate it under another run_name"
        )
    cfg.output_dir, cfg.run_name = str(folder.parent), folder.name
    res = finished(folder)
    if res is not None:
        print(f"{folder}: the evaluation already finished (results.json); nothing to do", flush=True)
        return {"run_dir": str(folder), "already_finished": True, "wall_time_s": res["wall_time_s"]}
    print(
        f"{folder}: the evaluation was cut before its results; an evaluation keeps no partial "
        "results, so it runs again from the start with its saved config",
        flush=True,
    )
    return None
