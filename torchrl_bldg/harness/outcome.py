"""How a recipe run ends: the final policy, the registration, ``summary.json`` and the exit status
(:class:`RunOutcome`, the part of :class:`~.run.RecipeRun` after its loop)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from ..tracking.run import COPY_TAG

EXIT_SIGNAL = {"SIGTERM": 143, "SIGINT": 130}


class RunOutcome:
    """Mixin of :class:`~.run.RecipeRun`: it reads the run's counters, validation and tracker."""

    def save_policy(self, module: torch.nn.Module, name: str = "policy", meta: Mapping[str, Any] | None = None) -> Path:
        """Save ``module`` as ``<run_dir>/<name>/`` (registry format, with the run's ``meta``)."""
        from ..tracking.registry import save_policy

        protocol = self._validation.protocol_id() if getattr(self, "_validation", None) is not None else None
        return save_policy(
            module,
            self.dir / name,
            meta={
                "recipe": self.recipe,
                "run_dir": str(self.dir),
                "val_protocol": protocol,
                **self.meta,
                **dict(meta or {}),
            },
        )

    def end(self, summary: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """After the loop: on a signal a checkpoint at this iteration boundary; when the run
        completed or hit its wall time, the final validation, ``policy/`` and the registration."""
        from ..tracking.run import git_info

        if self.summary is not None:  # already finished
            return self.summary
        out = {
            "env_steps": self.env_steps,
            "env_steps_offset": self.offset,
            "iterations": self.iteration,
            **dict(summary or {}),
        }
        if self.stop_requested:
            self.checkpoint()
        elif self.stopped in ("completed", "max_wall_time"):
            if self._validation is not None and self._val_iteration != self.iteration:
                self.validate()
            if self.stopped == "max_wall_time":
                self.checkpoint()
            if self._policy is not None:
                v = self.validation or {}
                pdir = self.save_policy(
                    self._policy,
                    "policy",
                    {
                        "iteration": self.iteration,
                        "env_steps": self.env_steps,
                        "validation": v,
                        "git": git_info()["git.commit"],
                    },
                )
                out.update(
                    policy_dir=str(pdir), policy_best_dir=str(self.dir / "policy_best"), registered=self.register(v)
                )
        return self.finish(out)

    def _already_finished(self) -> bool:
        """A resumed run that had completed and got no larger budget: say so, change nothing."""
        p = self.dir / "summary.json"
        if not (self.resumed and self.iteration >= self.total and p.is_file()):
            return False
        old = json.loads(p.read_text())
        if old.get("stopped") != "completed" or int(old.get("iterations", -1)) != self.iteration:
            return False
        print(
            f"{self.dir}: the run already finished ({self.iteration} "
            "iterations); nothing to do (give a larger budget to continue it)",
            flush=True,
        )
        self.summary = {**old, "already_finished": True, "exit_code": 0}
        return True

    def register(self, final_validation: Mapping[str, float]) -> dict[str, Any] | None:
        """Register ``policy_best/`` (and ``policy/``) under ``tracking.register_name``; never
        raises: a registry problem is returned as ``{"error": …}`` and the run is kept."""
        from ..tracking.registry import register_run

        tr, tc = self.tracker, self.cfg.tracking
        for art in ("policy_best", "policy"):
            if (self.dir / art).exists():
                tr.log_artifact(self.dir / art, art)
        if not tc.register_name or not tr.online or not tr.run_id:
            return None
        best = {
            "artifact_path": "policy_best",
            "val_cost": self.best.get("val_cost"),
            "step": self.best.get("env_steps"),
        }
        final = {"artifact_path": "policy", "val_cost": final_validation.get("cost"), "step": self.env_steps}
        try:
            if not tr.flush():  # the artifacts must be on the server before registering
                raise RuntimeError(f"tracking went offline before registering ({tr.offline_reason})")
            protocol = self._validation.protocol_id() if self._validation is not None else None
            tags = {"seed": self.cfg.seed, **{k: v for k, v in self.meta.items() if isinstance(v, (str, int, float))}}
            spec = getattr(self._policy, "obs_spec", None)  # the observation it reads, when not the paper's
            tags |= {"obs_spec": spec.describe()} if spec is not None and not spec.is_default else {}
            return register_run(
                tr.run_id,
                tc.register_name,
                best,
                final,
                uri=tr.uri,
                champion_alias=tc.register_alias,
                protocol=protocol,
                tags=tags,
            )
        except Exception as e:
            return {"error": f"{type(e).__name__}: {e}"}

    def finish(self, summary: Mapping[str, Any]) -> dict[str, Any]:
        """Write ``summary.json`` (``stopped``, ``signal``, ``exit_code`` 0 / 143 / 130, counters,
        validation, tracking state), log it and close the MLflow run."""
        out = {
            "run_dir": str(self.dir),
            "recipe": self.recipe,
            **dict(summary),
            "validation": self.validation,
            "best": self.best,
            "start_validation": self.start_validation,
            "rule_based_validation": self.baseline,
            "validation_env_steps": self.val_env_steps,
            "val_protocol": self._validation.protocol_id() if getattr(self, "_validation", None) is not None else None,
        }
        if self.stop_requested is not None:
            out.update(
                stopped="interrupted", signal=self.stop_requested, exit_code=EXIT_SIGNAL.get(self.stop_requested, 1)
            )
        else:
            out.update(stopped=self.stopped, exit_code=1 if self.stopped == "failed" else 0)
        out["wall_time_s"] = self.wall_time()
        if self.resumed_from is not None:
            out.update(
                resumed_from=str(self.resumed_from),
                skipped_checkpoints=[[str(p), why] for p, why in self.skipped_checkpoints],
            )
        tr = self.tracker
        if tr is not None:
            out["mlflow_run_id"] = tr.run_id
            if tr.copied_from:
                out[COPY_TAG] = tr.copied_from
            self._write_summary(out)
            tr.log_artifact(self.dir / "summary.json")
            tr.finish(
                {"completed": "FINISHED", "max_wall_time": "FINISHED", "failed": "FAILED"}.get(out["stopped"], "KILLED")
            )
            out.update(tracking_online=tr.online, tracking_offline_reason=tr.offline_reason)
            if tr.enabled and not tr.online:
                out["tracking_note"] = (
                    f"MLflow was unreachable: the run is in {tr.local_dir}; upload "
                    f"it with `python -m torchrl_bldg.tracking.sync {self.dir}`"
                )
        self._write_summary(out)
        self.summary = out
        return out

    def _write_summary(self, out: Mapping[str, Any]) -> None:
        tmp = self.dir / ".summary.json.tmp"
        tmp.write_text(json.dumps(out, indent=1, default=str))
        tmp.replace(self.dir / "summary.json")
