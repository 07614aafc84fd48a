"""Typed config fields: one checker for every config dataclass of the package.

A config value is checked against its field's annotation and converted where that is unambiguous:
an int where a float is declared becomes a float, a list where a tuple is declared becomes a tuple
(JSON and the command line give lists). Supported annotations: bool, int, float, str, dict,
``X | None``, ``Literal[...]`` (the closed choices of the package: placement, method, norms, scan
form, branches, orientation source), ``tuple[T, ...]`` and a dataclass of such fields (given as an
instance or as a dict of its fields, e.g. one `DataSource` of ``data.sources``). Anything else is
a bug in the config class and raises TypeError.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from typing import Any, Literal

from fdio_jax.errors import ConfigError


def coerce(key: str, value: Any, hint: Any) -> Any:
  """`value` checked against the annotation `hint`, converted where unambiguous.

  Args:
    key: the field's dotted name, e.g. "model.widths", for the error message.
    value: the value given (from a preset, the command line or a config.json).
    hint: the field's resolved annotation (`typing.get_type_hints`).

  Raises:
    ConfigError: `value` does not fit `hint`; the message names `key`, the expected type and the
      value.
  """
  origin, args = typing.get_origin(hint), typing.get_args(hint)
  if isinstance(hint, types.UnionType) or origin is typing.Union:
    if value is None and type(None) in args:
      return None
    others = [h for h in args if h is not type(None)]
    errors = []
    for option in others:
      try:
        return coerce(key, value, option)
      except ConfigError as e:
        errors.append(e)
    raise (
      errors[0]
      if len(others) == 1
      else ConfigError(f"config key {key!r}: expected {_describe(hint)}, got {value!r}")
    )
  if origin is Literal:
    if value not in args:
      raise ConfigError(f"config key {key!r}: expected one of {list(args)}, got {value!r}")
    return value
  if origin is tuple:
    if not isinstance(value, (list, tuple)):
      raise ConfigError(f"config key {key!r}: expected a tuple, got {value!r}")
    if len(args) == 2 and args[1] is Ellipsis:
      return tuple(coerce(f"{key}[{i}]", v, args[0]) for i, v in enumerate(value))
    if len(args) != len(value):
      raise ConfigError(f"config key {key!r}: expected {len(args)} values, got {value!r}")
    return tuple(coerce(f"{key}[{i}]", v, h) for i, (v, h) in enumerate(zip(value, args)))
  if dataclasses.is_dataclass(hint):
    return _coerce_dataclass(key, value, hint)
  if hint is float and isinstance(value, int) and not isinstance(value, bool):
    return float(value)
  if hint is dict and isinstance(value, dict):
    return {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
  if hint in (bool, int, float, str, dict):
    if not isinstance(value, hint) or (hint is int and isinstance(value, bool)):
      raise ConfigError(f"config key {key!r}: expected {hint.__name__}, got {value!r}")
    return value
  raise TypeError(f"config key {key!r}: unsupported annotation {hint!r}")


def _coerce_dataclass(key: str, value: Any, hint: type) -> Any:
  """A dataclass `hint` from an instance or a dict of its fields, every field coerced.

  Unknown or missing fields are refused; the class's own ``check()`` runs where it has one.
  """
  if isinstance(value, hint):
    value = dataclasses.asdict(value)
  if not isinstance(value, dict):
    raise ConfigError(f"config key {key!r}: expected a {hint.__name__} (a dict), got {value!r}")
  names = {f.name for f in dataclasses.fields(hint)}
  unknown = sorted(set(value) - names)
  if unknown:
    raise ConfigError(
      f"config key {key!r}: {hint.__name__} has no field {unknown[0]!r} (fields: {sorted(names)})"
    )
  hints = typing.get_type_hints(hint)
  try:
    instance = hint(**{k: coerce(f"{key}.{k}", v, hints[k]) for k, v in value.items()})
  except TypeError as e:  # a required field left out
    raise ConfigError(f"config key {key!r}: {e}") from None
  if hasattr(instance, "check"):
    instance.check(key)
  return instance


def check_fields(instance: Any, prefix: str) -> None:
  """Checks and converts (`coerce`) every field of a dataclass instance in place.

  Frozen dataclasses are converted through ``object.__setattr__``, as their ``__post_init__`` may.
  `prefix` names the instance's section in error messages ("model", "data", ...).
  """
  hints = typing.get_type_hints(type(instance))
  for field in dataclasses.fields(instance):
    value = coerce(f"{prefix}.{field.name}", getattr(instance, field.name), hints[field.name])
    object.__setattr__(instance, field.name, value)


def require(condition: bool, key: str, message: str) -> None:
  """Raises ConfigError ``config key KEY: MESSAGE`` unless `condition` (a range check)."""
  if not condition:
    raise ConfigError(f"config key {key!r}: {message}")


def _describe(hint: Any) -> str:
  return " or ".join(getattr(h, "__name__", repr(h)) for h in typing.get_args(hint))


class ConfigSection:
  """Base of the config sections: a field the schema lacks cannot be set.

  So a typo in a preset (``config.train.epoch = 4`` for ``epochs``) is an error naming the nearest
  field, instead of an attribute nobody reads.
  """

  def __setattr__(self, name: str, value: Any) -> None:
    names = [f.name for f in dataclasses.fields(self)]
    if name not in names:
      near = difflib.get_close_matches(name, names, n=1)
      hint = f"; did you mean {near[0]!r}?" if near else f" (fields: {', '.join(names)})"
      raise ConfigError(f"{type(self).__name__} has no field {name!r}{hint}")
    object.__setattr__(self, name, value)
