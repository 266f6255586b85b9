"""torchrl_falcon: TD-FALCON fusion-ART learners and their multi-agent tasks, native to TorchRL."""
from .envs import MinefieldEnv

__version__ = "0.1.0"
__all__ = ["MinefieldEnv", "__version__"]
