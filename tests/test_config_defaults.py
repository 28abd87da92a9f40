"""Every default written once (issue 34): the schema dataclasses (recipes/configs/schema.py and the
library sections it names) hold each key's default and comment; a recipe's YAML sets only the values
where the recipe differs, each with a comment saying why; ``--help`` renders every key of the composed
config with its value and comment (the YAML's where it sets the key, else the dataclass field's)."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
import yaml
from omegaconf import OmegaConf

from torchrl_bldg.harness import TrainConfig
from torchrl_bldg.harness.config import compose_config, keys_of, load_config
from torchrl_bldg.harness.help import _yaml_comments, field_comments, help_text
from torchrl_bldg.modules import ModelConfig

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))
from configs import schema  # noqa: E402  (registers every <recipe>_schema)

CONFIGS = ROOT / "recipes" / "configs"
RECIPES = {
    "es": schema.ESRecipeConfig,
    "ppo": schema.PPORecipeConfig,
    "dpc": schema.DPCRecipeConfig,
    "two_stage": schema.TwoStageConfig,
    "evaluate": schema.EvaluateConfig,
    "plant_refine": schema.RefineConfig,
}
#: defaults a YAML still repeats: ForecastNoise lives in torchrl_bldg/data/forecast_noise.py, whose field
#: comments are terser than the YAML's; the section stays in evaluate.yaml until they move there
REPEATED = {"evaluate": {"mpc.forecast_noise.T_out_std", "mpc.forecast_noise.Q_rel_std", "mpc.forecast_noise.ar"}}


def _leaves(d: dict, prefix: str = ""):
    for k, v in d.items():
        if isinstance(v, dict) and v:
            yield from _leaves(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


@pytest.mark.parametrize("recipe", RECIPES)
def test_each_yaml_sets_only_what_differs_from_the_schema_each_with_why(recipe):
    text = (CONFIGS / f"{recipe}.yaml").read_text()
    raw = yaml.safe_load(text)
    assert raw.pop("defaults")[0] == f"{recipe}_schema"
    default = OmegaConf.to_container(OmegaConf.structured(RECIPES[recipe]), resolve=False)
    repeated, comments = [], _yaml_comments(text)
    for key, value in _leaves(raw):
        node = default
        for part in key.split("."):
            node = node[part]
        if value == node:
            repeated.append(key)
        assert comments.get(key), f"{recipe}.yaml {key}: no comment saying why it differs from the schema"
    assert sorted(repeated) == sorted(REPEATED.get(recipe, ())), f"{recipe}.yaml repeats schema defaults"


def test_key_values_are_as_before():
    """A few values of each resolved config (the whole resolved configs were checked equal to the
    pre-issue-34 YAMLs' once, by hand)."""
    es = load_config(CONFIGS / "es.yaml", ["seed=5"])
    assert (es.es.population_size, es.es.episodes_per_member, es.es.lr, es.es.seed) == (128, 2, 0.01, 5)
    assert (es.policy.init_action, es.policy.obs_norm, es.train.generations, es.output_dir) == (
        "rule-based",
        True,
        300,
        "outputs/es",
    )
    assert es.validation.days[0] == [7, 2] and (es.tracking.experiment, es.tracking.register_name) == ("bldg-es",) * 2
    ppo = load_config(CONFIGS / "ppo.yaml")
    assert (ppo.ppo.actor_lr, ppo.train.eval_every, ppo.train.checkpoint_every, ppo.train.log_checkpoints) == (
        5e-5,
        2,
        5,
        False,
    )
    assert (ppo.train.total_env_steps, ppo.model.init_std, ppo.tracking.register_name) == (2_800_000, 0.1, "bldg-ppo")
    dpc = load_config(CONFIGS / "dpc.yaml")
    assert (dpc.dpc.warmup_steps, dpc.dpc.steps, dpc.train.eval_every, dpc.train.checkpoint_every) == (10, 400, 10, 20)
    assert (dpc.policy.init_action, dpc.policy.obs_norm, dpc.tracking.experiment) == ("center", False, "bldg-dpc")
    two = load_config(CONFIGS / "two_stage.yaml")
    assert (two.local, two.preset, two.budget.es_wall_time_s, two.es.generations, two.ppo.total_env_steps) == (
        "dpc",
        None,
        840.0,
        150,
        5_600_000,
    )
    paper = load_config(CONFIGS / "two_stage.yaml", ["preset=paper"])
    assert (paper.preset, paper.local, paper.es.population_size, paper.dpc.steps) == ("paper", "ppo", 683, 600)
    ev = load_config(CONFIGS / "evaluate.yaml")
    assert ev.controllers == ["models:/bldg-es@champion", "mpc-rom", "mpc-lin", "rule-based", "oracle"]
    assert (ev.cases.dr_seed, ev.mpc.horizon, ev.mpc.forecast_noise.ar, ev.output_dir) == (
        2026,
        48,
        0.95,
        "outputs/evaluate",
    )
    ref = load_config(CONFIGS / "plant_refine.yaml")
    assert ref.finetune == [
        "dpc.steps=200",
        "dpc.lr=3e-4",
        "dpc.lr_final=3e-5",
        "dpc.warmup_steps=0",
        "train.max_wall_time_s=300",
    ]
    assert (ref.tracking.experiment, ref.tracking.register_name, ref.dr_seed) == (
        "bldg-plant-refine",
        "bldg-dpc-refine",
        11,
    )


def _help_keys(text: str) -> dict[str, str]:
    """``{"section.key": comment}`` of the key lines of a ``--help`` text."""
    out: dict[str, str] = {}
    stack: list[str] = []
    for line in text[text.index("config keys (") :].splitlines()[1:]:
        m = re.match(r"( *)(\w+):(.*)$", line)
        if not m:
            assert not line.strip() or line.startswith("#"), line
            continue
        stack = stack[: len(m.group(1)) // 2] + [m.group(2)]
        out[".".join(stack)] = m.group(3).partition("  # ")[2].strip()
    return out


@pytest.mark.parametrize("recipe", RECIPES)
def test_help_lists_every_key_with_its_value_and_a_comment(recipe):
    path = CONFIGS / f"{recipe}.yaml"
    text = help_text(recipe, path, f"recipes/{recipe}.py")
    listed = _help_keys(text)
    assert sorted(listed) == sorted(keys_of(compose_config(path)))
    assert [k for k, c in listed.items() if not c] == [], "keys without a comment"
    assert "_schema" not in text and text.count("\n# ") >= 2  # the YAML's header, not its defaults list


def test_help_takes_the_yaml_comment_where_the_yaml_sets_the_key():
    text = help_text("ES", CONFIGS / "es.yaml", "recipes/es.py")
    assert "  population_size: 128      # this recipe's budget" in text  # es.yaml
    assert "  sigma: 0.02               # perturbation scale" in text  # ESConfig's field comment
    assert "  seed: ${seed}" in text  # the interpolation as written
    assert "output_dir: outputs/es" in text and "\ntask:                       # The training task" in text


def test_field_comments_read_every_field_form():
    c = field_comments(schema.ESTrainConfig)
    assert c["generations"].startswith("ES generations") and c["max_wall_time_s"].startswith("s; stop")  # inherited
    assert (
        c["snapshot_env_steps"].startswith("[N, ...]: save the policy") and "compute_curve" in c["snapshot_env_steps"]
    )
    assert field_comments(ModelConfig)["hidden"] == "from scratch only (a warm start takes the ES architecture)"
    assert set(field_comments(TrainConfig)) == set(TrainConfig.__dataclass_fields__)
    for cls in {c for c in vars(schema).values() if isinstance(c, type) and hasattr(c, "__dataclass_fields__")}:
        assert set(field_comments(cls)) <= set(cls.__dataclass_fields__), cls
