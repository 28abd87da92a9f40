"""Stage 2: PPO from TorchRL components (collector, GAE, ClipPPOLoss, replay buffer) — algorithm only, no I/O."""

from .trainer import PPOConfig, PPOTrainer, episode_stats, make_ppo, ppo_update

__all__ = ["PPOConfig", "PPOTrainer", "episode_stats", "make_ppo", "ppo_update"]
