"""Config dataclasses derived from the declarations they configure, so that each option has one home.

An env's options are its constructor's keyword-only arguments (:func:`signature_config`); a
learner's may be the fields of a parameter dataclass (``TDFalconLearnerConfig``). The derived
field keeps the declared default and a type the command line can parse (:func:`option_type`).
"""
from __future__ import annotations

import dataclasses
import inspect
import types
import typing

PLAIN = (bool, int, float, str)


class Names(str):
    """The command-line type of a list of names or parts (``"a,b"``): ``"none"`` is the empty
    list, an explicit value, where a field left at None takes its default."""

    keeps_none = True


def option_type(hint):
    """The command-line type of a declared type: a ``Literal`` choice, a list of names or parts
    (``tuple[X, ...]``) and a name-or-object union are strings; unions keep their plain members.

    >>> option_type(typing.Literal["a", "b"]), option_type(int | None)
    (<class 'str'>, int | None)
    >>> option_type(tuple[str, ...]).__name__
    'Names'
    """
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return Names
    if origin is typing.Literal:
        return str
    if origin in (typing.Union, types.UnionType):
        kept = []
        for arg in args:
            t = type(None) if arg is type(None) else option_type(arg)
            if (t is type(None) or t in PLAIN + (Names,) or typing.get_origin(t) is tuple) and t not in kept:
                kept.append(t)
        out = kept[0]
        for t in kept[1:]:
            out = out | t
        return out
    return hint


def signature_config(cls, name: str, module: str, skip=("batch_size", "device", "seed")) -> type:
    """A dataclass ``name`` of ``cls``'s keyword-only constructor options (or a builder
    function's keyword-only arguments) except ``skip``,
    with their defaults, for the trainer's config files and overrides; ``module`` is where it
    is bound (for pickle: spawned sweep workers rebuild configs by name)."""
    init = cls if inspect.isfunction(cls) else cls.__init__  # a class, or a function that builds the env
    hints = typing.get_type_hints(init)
    params = [p for p in inspect.signature(init).parameters.values()
              if p.kind is p.KEYWORD_ONLY and p.name not in skip]
    config = dataclasses.make_dataclass(name, [(p.name, option_type(hints[p.name]), p.default) for p in params])
    config.__module__ = module
    config.__doc__ = (f"Options of :{'func' if inspect.isfunction(cls) else 'class'}:`~{cls.__module__}."
                      f"{cls.__name__}`, derived from its signature (its docstring explains each); a choice is "
                      f"its name here.")
    return config
