"""Fusion-ART core and the TD-FALCON policy."""
from .encoding import ComplementCoder, minefield_complement_dims
from .fusion_art import FusionART
from .td_falcon import TDFalconPolicy, bounded_q_target
from .td_falcon_config import FALCON_CONFIGS, TDFalconConfig, make_config

__all__ = ["ComplementCoder", "FALCON_CONFIGS", "FusionART", "TDFalconConfig", "TDFalconPolicy",
           "bounded_q_target", "make_config", "minefield_complement_dims"]
