"""TorchRL environments of the paper's two tasks."""
from ._grid import write_gif
from .minefield import OUTCOMES, PRESETS, MinefieldEnv, rollout_gif
from .prey import PREY_POLICIES, EscapePrey, PreyPolicy, RandomPrey, StationaryPrey
from .pursuit import OUTCOMES as PURSUIT_OUTCOMES
from .pursuit import STATES as PURSUIT_STATES
from .pursuit import PursuitEnv

__all__ = [
    "MinefieldEnv", "OUTCOMES", "PRESETS", "rollout_gif", "write_gif",
    "PursuitEnv", "PURSUIT_OUTCOMES", "PURSUIT_STATES",
    "PREY_POLICIES", "PreyPolicy", "EscapePrey", "RandomPrey", "StationaryPrey",
]
