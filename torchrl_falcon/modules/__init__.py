"""Fusion-ART core and the TD-FALCON policy; the Q-networks of the BP / RPROP baselines."""
from .encoding import ComplementCoder, minefield_complement_dims
from .exploration import TrialEpsilonGreedy
from .fusion_art import FusionART
from .lookahead import LookaheadOverride, apply_lookahead
from .q_network import QNetwork, q_value_network
from .td_falcon import TDFalconPolicy, bounded_q_target
from .td_falcon_config import FALCON_CONFIGS, ReadoutConfig, TDFalconConfig, make_config

__all__ = ["ComplementCoder", "FALCON_CONFIGS", "FusionART", "LookaheadOverride", "QNetwork", "ReadoutConfig",
           "TDFalconConfig",
           "TDFalconPolicy", "TrialEpsilonGreedy", "apply_lookahead", "bounded_q_target", "make_config",
           "minefield_complement_dims", "q_value_network"]
