"""Nested option dicts (from a config file or the command line) → frozen parameter dataclasses.

``{"mrf1": {"particles": 20, "weights": {"theta1": 0.3}}}`` becomes ``Params(mrf1=Mrf1Params(
particles=20, weights=Mrf1Weights(theta1=0.3)))``; lists become tuples where the field is a tuple;
an unknown key is a :class:`~spinemocap.errors.ConfigError` that lists the known ones.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, TypeVar

from spinemocap.errors import ConfigError

T = TypeVar("T")


def from_options(cls: type[T], options: dict[str, Any] | None, *, where: str = "options") -> T:
    """Build dataclass ``cls`` from a (nested) dict of options."""
    options = {} if options is None else dict(options)
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls} is not a dataclass")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(options) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown option(s) {', '.join(unknown)}; choose from: {', '.join(sorted(names))}")
    kwargs: dict[str, Any] = {}
    for key, value in options.items():
        hint = hints[key]
        if dataclasses.is_dataclass(hint) and isinstance(hint, type):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}.{key}: expected a table of options, got {value!r}")
            kwargs[key] = from_options(hint, value, where=f"{where}.{key}")
        elif typing.get_origin(hint) is tuple and isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
