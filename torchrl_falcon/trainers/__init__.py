"""Learners, the trial loop, configs and their registries."""
from .config import ExperimentConfig, LoggingConfig, TrainerConfig, apply_overrides, load_config
from .learner import Learner, RandomConfig, RandomLearner
from .metrics import TrialRecorder, minefield_trial_summary
from .plots import plot_runs
from .q_learner import BPConfig, QLearner, RPROPConfig
from .registry import ENVS, LEARNERS, MinefieldConfig, PursuitConfig
from .trial_loop import Trainer

__all__ = ["BPConfig", "ENVS", "LEARNERS", "ExperimentConfig", "Learner", "LoggingConfig", "MinefieldConfig",
           "PursuitConfig", "QLearner", "RPROPConfig", "RandomConfig", "RandomLearner", "Trainer", "TrainerConfig", "TrialRecorder",
           "apply_overrides", "load_config", "minefield_trial_summary", "plot_runs"]
