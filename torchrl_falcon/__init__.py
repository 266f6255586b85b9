"""torchrl_falcon: TD-FALCON fusion-ART learners and their multi-agent tasks, native to TorchRL."""
from ._kernel_cache import renew as _renew_kernel_cache

_renew_kernel_cache()  # before any kernel is compiled or loaded from Numba's cache

from .envs import MinefieldEnv  # noqa: E402

__version__ = "0.1.0"
__all__ = ["MinefieldEnv", "__version__"]
