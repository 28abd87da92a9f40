"""torchrl_bldg: grid-interactive multi-zone HVAC control with TorchRL.

Layers (each imports only from the ones before it):
``building`` (ROM, power, costs, system identification) → ``energyplus`` (the real plant)
→ ``data`` (exogenous series, DR events, shipped assets) → ``envs`` → ``modules`` →
``es`` / ``ppo`` → ``control`` → ``evaluation`` → ``tracking``.
"""

__version__ = "0.1.0"
