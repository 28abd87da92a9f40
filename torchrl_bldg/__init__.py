"""torchrl_bldg: grid-interactive multi-zone HVAC control with TorchRL.

Layers (each imports only from the ones before it; docs/DESIGN.md, checked by
tests/test_layers.py): ``building`` → ``energyplus`` → ``data`` → ``envs`` → ``modules`` →
``es`` / ``ppo`` / ``dpc`` → ``control`` → ``evaluation`` → ``tracking``.

Importing this package registers the Gymnasium id :data:`ENV_ID` cheaply (a string entry
point: neither torch nor torchrl is imported until ``gymnasium.make``), so
``gymnasium.make("torchrl_bldg:torchrl_bldg/FiveZone-v0")`` works in a fresh process.
"""

__version__ = "0.1.0"

#: Gymnasium id of :class:`torchrl_bldg.envs.FiveZoneGymEnv` (one 288-step day per episode)
ENV_ID = "torchrl_bldg/FiveZone-v0"
_ENTRY_POINT = "torchrl_bldg.envs.gym_env:FiveZoneGymEnv"
_MAX_EPISODE_STEPS = 288  # = building.constants.STEPS_PER_DAY (not imported: keep this module import-free)


def register_gym_env() -> bool:
    """Register :data:`ENV_ID` with Gymnasium (idempotent); False when Gymnasium is not installed."""
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return False
    if ENV_ID not in gymnasium.envs.registry:
        gymnasium.register(id=ENV_ID, entry_point=_ENTRY_POINT, max_episode_steps=_MAX_EPISODE_STEPS)
    return True


register_gym_env()
