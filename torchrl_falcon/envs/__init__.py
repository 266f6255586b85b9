"""TorchRL environments of the paper's two tasks."""
from .minefield import OUTCOMES, PRESETS, MinefieldEnv, rollout_gif

__all__ = ["MinefieldEnv", "OUTCOMES", "PRESETS", "rollout_gif"]
