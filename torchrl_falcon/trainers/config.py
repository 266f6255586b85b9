"""Experiment configs: dataclasses with real defaults, TOML files and ``key=value`` overrides.

An experiment is an env (a name in :data:`~torchrl_falcon.trainers.registry.ENVS` and
its options), a learner (a name in :data:`~torchrl_falcon.trainers.registry.LEARNERS`
and its options), the trainer's settings and the logging settings. Every env and learner
constructor argument appears in its config dataclass with the same default: the env configs
are derived from the constructors (:mod:`~torchrl_falcon.trainers.options`).

Overrides are ``section.field=value`` (``env.size=32``, ``learner.alpha=0.1``,
``trainer.trials=500``) or a bare field name when it is unique across the sections
(``trials=500``), plus the aliases of :data:`ALIASES` (``agents=4``, ``reward=delayed``). A
section may hold one of its own, reached with one more dot (``learner.readout.tie_break=upper``;
``[learner.readout]`` in a TOML file).
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from .registry import ENVS, LEARNERS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

CONFIG_DIR = Path(__file__).resolve().parent / "configs"

#: short names accepted on the command line.
ALIASES = {"agents": "env.num_agents", "reward": "env.reward_scheme", "predators": "env.num_predators",
           "state": "env.state", "seeds": "trainer.seeds", "seed": "trainer.seed", "trials": "trainer.trials",
           "out": "trainer.out", "resume": "trainer.resume", "device": "trainer.device"}


@dataclass
class TrainerConfig:
    """Settings of the trial loop.

    Attributes:
        trials: trials per parallel run (the paper: 3000 for the minefield).
        seeds: parallel runs, stepped as one batch of fields (the paper averages 10).
        seed: base seed; the env, the learner and torch's global RNG derive from it.
        window: trials per reported window (the paper: 100).
        checkpoint_every: save a checkpoint every this many trials (0: only at the end
            and on Ctrl-C).
        out: run folder (config, metrics, logs, checkpoint, summary, figures).
        resume: a run folder to continue bit-exactly, or None.
        device: torch device of env and learner.
        threads: torch intra-op threads for the run (0: leave torch's default). Small
            batches run best on 1 thread, and parallel runs on a small machine need it.
        progress: show a tqdm bar with the live success rate.
    """

    trials: int = 3000
    seeds: int = 10
    seed: int = 0
    window: int = 100
    checkpoint_every: int = 500
    out: str = "runs/default"
    resume: str | None = None
    device: str = "cpu"
    threads: int = 0
    progress: bool = True


@dataclass
class LoggingConfig:
    """Loggers (any of ``"csv"``, ``"tensorboard"``) and what goes to them."""

    loggers: tuple[str, ...] = ("csv",)
    figures: bool = True


@dataclass
class ExperimentConfig:
    env: str = "minefield"
    learner: str = "td_falcon"
    env_options: Any = None
    learner_options: Any = None
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)

    def __post_init__(self):
        if self.env not in ENVS:
            raise ValueError(f"env={self.env!r} is not registered; expected one of {sorted(ENVS)}")
        if self.learner not in LEARNERS:
            raise ValueError(f"learner={self.learner!r} is not registered; expected one of {sorted(LEARNERS)}")
        if self.env_options is None:
            self.env_options = ENVS[self.env].config()
        if self.learner_options is None:
            self.learner_options = LEARNERS[self.learner].config()
        validate_trainer(self.trainer, self.logging)

    def sections(self) -> dict[str, Any]:
        return {"env": self.env_options, "learner": self.learner_options, "trainer": self.trainer,
                "logging": self.logging}

    def to_dict(self) -> dict:
        """``{"env": {"name": ..., **options}, "learner": {...}, "trainer": {...}, "logging": {...}}``."""
        return {"env": {"name": self.env, **dataclasses.asdict(self.env_options)},
                "learner": {"name": self.learner, **dataclasses.asdict(self.learner_options)},
                "trainer": dataclasses.asdict(self.trainer), "logging": dataclasses.asdict(self.logging)}

    @classmethod
    def from_dict(cls, data: dict) -> ExperimentConfig:
        """Inverse of :meth:`to_dict`; ``env`` and ``learner`` may also be plain names."""
        unknown = set(data) - {"env", "learner", "trainer", "logging"}
        if unknown:
            raise ValueError(f"unknown config section(s) {sorted(unknown)}; expected env, learner, trainer, logging")
        chosen = {}
        for section, registry, default in (("env", ENVS, "minefield"), ("learner", LEARNERS, "td_falcon")):
            value = data.get(section, default)
            opts = dict(value) if isinstance(value, dict) else {"name": value}
            name = opts.pop("name", default)
            if name not in registry:
                raise ValueError(f"{section}={name!r} is not registered; expected one of {sorted(registry)}")
            chosen[section] = (name, _build(registry[name].config, opts, section))
        return cls(env=chosen["env"][0], learner=chosen["learner"][0], env_options=chosen["env"][1],
                   learner_options=chosen["learner"][1],
                   trainer=_build(TrainerConfig, data.get("trainer", {}), "trainer"),
                   logging=_build(LoggingConfig, data.get("logging", {}), "logging"))


def validate_trainer(trainer: TrainerConfig, logging: LoggingConfig) -> None:
    for name in ("trials", "seeds", "window"):
        value = getattr(trainer, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"trainer.{name}={value!r} must be an int >= 1")
    if isinstance(trainer.threads, bool) or not isinstance(trainer.threads, int) or trainer.threads < 0:
        raise ValueError(f"trainer.threads={trainer.threads!r} must be an int >= 0")
    if trainer.checkpoint_every < 0:
        raise ValueError(f"trainer.checkpoint_every={trainer.checkpoint_every} must be >= 0")
    try:
        device = torch.device(trainer.device)
    except (RuntimeError, TypeError):
        raise ValueError(f"trainer.device={trainer.device!r} is not a torch device; e.g. 'cpu', 'cuda', 'cuda:0'") \
            from None
    if device.type == "cuda" and (not torch.cuda.is_available() or (device.index or 0) >= torch.cuda.device_count()):
        raise ValueError(f"trainer.device={trainer.device!r}: this machine has {torch.cuda.device_count()} CUDA "
                         f"device(s); use 'cpu'" + (" or cuda:0 .. cuda:" + str(torch.cuda.device_count() - 1)
                                                   if torch.cuda.device_count() else ""))
    bad = [x for x in logging.loggers if x not in ("csv", "tensorboard")]
    if bad:
        raise ValueError(f"logging.loggers has {bad}; valid loggers are 'csv' and 'tensorboard'")


def _build(cls, values: dict, section: str):
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(values) - names
    hints = typing.get_type_hints(cls)
    if unknown:
        nested = [f"{section}.{k}.{f.name}" for k, t in hints.items() if dataclasses.is_dataclass(t)
                  for f in dataclasses.fields(t)]
        near = "".join(_did_you_mean(name, nested) for name in sorted(unknown))
        raise ValueError(f"unknown {section} option(s) {sorted(unknown)}{near}; valid: {sorted(names)}")
    out = {}
    for k, v in values.items():
        if dataclasses.is_dataclass(hints[k]):  # a section of its own (e.g. learner.readout)
            if not isinstance(v, (dict, hints[k])):
                raise ValueError(f"{section}.{k}={v!r} is a section of options; set its fields, e.g. "
                                 f"{section}.{k}.{dataclasses.fields(hints[k])[0].name}=...")
            out[k] = _build(hints[k], v, f"{section}.{k}") if isinstance(v, dict) else v
        else:
            out[k] = _coerce(v, hints[k], f"{section}.{k}")
    return cls(**out)


def _coerce(value: Any, hint: Any, name: str) -> Any:
    """Convert a TOML or command-line value to the field's type, or raise naming it."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        keeps = any(getattr(a, "keeps_none", False) for a in args)  # "none" is a value of its own there
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null") and not keeps):
            if type(None) in args:
                return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _coerce(value, arg, name)
            except ValueError as err:
                errors.append(str(err))
        raise ValueError(errors[0] if errors else f"{name}={value!r} is not valid")
    if origin is tuple:
        # "0.2,0.2,0.5", "(0.2, 0.2, 0.5)" and "[0.2, 0.2, 0.5]" all read as a tuple
        items = value.strip().strip("()[]").split(",") if isinstance(value, str) else list(value)
        return tuple(_coerce(v.strip() if isinstance(v, str) else v, args[0], name) for v in items if v != "")
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "false", "0", "no"):
            return value.lower() in ("true", "1", "yes")
        raise ValueError(f"{name}={value!r} must be a bool (true/false)")
    if hint is int:
        if isinstance(value, bool):
            raise ValueError(f"{name}={value!r} must be an int")
        try:
            as_float = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name}={value!r} must be an int") from None
        if not math.isfinite(as_float) or as_float != int(as_float):
            raise ValueError(f"{name}={value!r} must be an int")
        return int(as_float)
    if hint is float:
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name}={value!r} must be a number") from None
    if hint is str or getattr(hint, "keeps_none", False):
        return str(value)
    return value


#: the named config an experiment starts from when none is given, per env: the best set found
DEFAULT_CONFIGS = {"minefield": "minefield", "pursuit": "pursuit_cat", "gym": "gym", "pettingzoo": "pettingzoo",
                   "vmas": "vmas"}


def experiment_config(overrides: list[str]) -> ExperimentConfig:
    """The experiment of ``torchrl-falcon train *overrides``: the config named by ``config=``
    (else the env's default, :data:`DEFAULT_CONFIGS`, for the env that ``env=`` names or the
    minefield) with the other overrides applied.

    Examples:
        >>> cfg = experiment_config(["agents=2", "reward=delayed"])  # the best minefield set
        >>> cfg.learner_options.params, cfg.env_options.move_order, cfg.env_options.reward_scheme
        ('best', 'turns', 'delayed')
        >>> experiment_config(["config=minefield_immediate"]).learner_options.params  # the paper's
        'paper'
    """
    # items without "=" are left to apply_overrides, which names them
    pairs = [(o.partition("=")[0].strip(), o.partition("=")[2].strip()) if "=" in o else (None, None)
             for o in overrides]
    named = [value for key, value in pairs if key == "config"]
    if len(named) > 1:
        raise ValueError(f"config= given more than once in {list(overrides)}")
    env = [value.partition(":")[0] for key, value in pairs if key == "env"]
    base = named[0] if named else DEFAULT_CONFIGS.get(env[-1] if env else "minefield")
    rest = [o for o, (key, _) in zip(overrides, pairs) if key != "config"]
    return apply_overrides(load_config(base), rest)


def load_config(name_or_path: str | None = None) -> ExperimentConfig:
    """An :class:`ExperimentConfig` from a TOML file (a path, or a name in ``configs/``).

    A file may start from another named config with ``extends = "NAME"``: its sections then
    change only the options they list (an env or learner section naming another entry
    replaces that section whole).

    Examples:
        >>> load_config("minefield_lab_turns").env_options.move_order  # extends minefield_lab
        'turns'
        >>> load_config("minefield_lab_turns").learner_options.params
        'lab'
    """
    if name_or_path is None:
        return ExperimentConfig()
    return ExperimentConfig.from_dict(_read_toml(name_or_path, ()))


def _read_toml(name_or_path: str, seen: tuple) -> dict:
    path = Path(name_or_path)
    if not path.exists():
        path = CONFIG_DIR / f"{name_or_path.removesuffix('.toml')}.toml"
    if not path.exists():
        names = sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))
        raise ValueError(f"config={name_or_path!r} is neither a file nor a named config; named configs: {names}")
    with open(path, "rb") as f:
        data = tomllib.load(f)
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str) or base in seen:
        raise ValueError(f"{path}: extends={base!r} must name another config, without a cycle")
    merged = _read_toml(base, seen + (str(name_or_path),))
    for section, values in data.items():
        if not isinstance(values, dict) or section not in merged:
            merged[section] = values
        elif section in ("env", "learner") and values.get("name", merged[section].get("name")) != \
                merged[section].get("name"):
            merged[section] = values
        else:
            merged[section] = _merge(merged[section], values)
    return merged


def _merge(base: dict, values: dict) -> dict:
    """``base`` with ``values`` applied; a nested table (``[learner.readout]``) changes only its
    listed fields."""
    out = dict(base)
    for k, v in values.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def apply_overrides(cfg: ExperimentConfig, overrides: list[str]) -> ExperimentConfig:
    """Return a copy of ``cfg`` with ``key=value`` overrides applied (see the module doc).

    ``env=NAME`` / ``learner=NAME`` pick a registry entry first; switching to another
    entry starts from that entry's defaults.

    Examples:
        >>> cfg = apply_overrides(ExperimentConfig(), ["agents=4", "trials=50", "env.size=32"])
        >>> cfg.env_options.num_agents, cfg.trainer.trials, cfg.env_options.size
        (4, 50, 32)
    """
    data = cfg.to_dict()
    pairs = []
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} is not of the form key=value")
        key, value = item.split("=", 1)
        key, value = ALIASES.get(key.strip(), key.strip()), value.strip()
        if key == "env" and ":" in value:  # env=gym:CartPole-v1 is env=gym env.task=CartPole-v1
            value, task = value.split(":", 1)
            pairs += [(key, value), ("env.task", task)]
            continue
        pairs.append((key, value))
    for key, value in pairs:
        if key in ("env", "learner") and data[key]["name"] != value:
            data[key] = {"name": value}
    data = ExperimentConfig.from_dict(data).to_dict()  # fills the defaults of a new entry
    for key, value in pairs:
        if key in ("env", "learner"):
            continue
        section, name = key.split(".", 1) if "." in key and key.split(".", 1)[0] in data else \
            (_find_section(data, key), key)
        if section not in data:
            raise ValueError(f"unknown section {section!r} in {key!r}; expected env, learner, trainer or logging")
        *path, leaf = name.split(".")
        options = data[section]
        for part in path:  # a nested section, e.g. learner.readout.tie_break
            options = options.get(part) if isinstance(options, dict) else None
        if not isinstance(options, dict) or leaf not in options or name == "name" or isinstance(options[leaf], dict):
            valid = sorted(_flat_names(data[section]))
            raise ValueError(f"unknown option {key!r}{_did_you_mean(leaf, [f'{section}.{v}' for v in valid])}; "
                             f"valid {section} options: {valid}")
        options[leaf] = value
    return ExperimentConfig.from_dict(data)


def _flat_names(options: dict, prefix: str = "") -> list[str]:
    """The option names of a section, a nested section's as ``sub.field``."""
    out = []
    for k, v in options.items():
        if k == "name" and not prefix:
            continue
        out += _flat_names(v, f"{prefix}{k}.") if isinstance(v, dict) else [prefix + k]
    return out


def _did_you_mean(name: str, valid: list[str]) -> str:
    """``" (did you mean ...?)"`` naming the options of a nested section that ``name`` spells
    flat (``tie_break`` or ``readout_prefer`` for ``learner.readout.tie_break`` / ``.prefer``)."""
    near = []
    for option in valid:
        *path, leaf = option.split(".")
        sub = path[-1] if len(path) > 1 else None
        if sub and name.split(".")[-1] in (leaf, f"{sub}_{leaf}", f"{leaf}_{sub}"):
            near.append(option)
    return f" (did you mean {' or '.join(near)}?)" if near else ""


def _find_section(sections: dict, key: str) -> str:
    owners = [name for name, opts in sections.items() if key in _flat_names(opts)]
    if len(owners) == 1:
        return owners[0]
    if not owners:
        valid = sorted(ALIASES) + [f"{s}.{k}" for s, opts in sections.items() for k in _flat_names(opts)]
        raise ValueError(f"unknown option {key!r}{_did_you_mean(key, valid)}; valid options: {', '.join(valid)}")
    raise ValueError(f"option {key!r} is ambiguous; write it as one of {[f'{s}.{key}' for s in owners]}")


def save_config(cfg: ExperimentConfig, path: str | Path) -> None:
    """Write the config as JSON (what a run folder keeps, and what ``resume`` reads)."""
    Path(path).write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")


def read_config(path: str | Path) -> ExperimentConfig:
    return ExperimentConfig.from_dict(json.loads(Path(path).read_text()))
