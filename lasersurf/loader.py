"""The one strict loader: a frozen dataclass from a mapping (a TOML table, a JSON document).

Not a stage and not wiring: the foundation every stage builds its options and documents on. It
imports only the standard library, and the stages may import it (``tests/test_import_rules.py``).

What a field accepts is read from the class's type annotations (:func:`typing.get_type_hints`)
and from its :func:`limits` metadata::

    @dataclass(frozen=True)
    class Options:
        threshold: float = field(default=0.1, metadata=limits(0, 1e6, lo_open=True))
        plane: Literal["tls", "paper"] = "tls"
        initial: tuple[int, int] = field(default=(3, 6), metadata=limits(1, 1000))

    load(Options, {"threshold": 0.5}, source="scan.toml", section="[fit]", error=MyError)

An unknown key, a missing one, a wrong type or a value out of range raises ``error`` with one line
naming the source, the section and the key, what was expected and what was given::

    scan.toml: [fit] threshold: expected a number in (0, 1000000.0], got -1

Types understood: ``bool``, ``int`` (not bool; numpy integers accepted), ``float`` (integers
accepted and converted; NaN and infinities refused), ``str``, ``Literal[...]`` (the choices),
``X | None``, ``tuple[T, ...]`` and ``tuple[T1, T2, ...]`` (from a list or tuple),
``list[T]``, ``dict[str, T]``, nested dataclasses (from a mapping) and ``Any``. :func:`limits`
adds bounds (on numbers, or on each item of a tuple or list), choices and distinct items.

A class may call :func:`check_fields` in its ``__post_init__`` so that building it in Python is
checked by the same rules; :func:`load` prefixes the source and section to the errors such a
``__post_init__`` raises for checks across fields.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

T = TypeVar("T")
_LIMITS = "lasersurf.limits"
_COUNTS = {2: "two", 3: "three", 4: "four"}


class LoadError(ValueError):
    """A mapping that does not fit the dataclass (the default error of :func:`load`)."""


@dataclass(frozen=True)
class Limits:
    """Bounds and choices of a field (see :func:`limits`)."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[Any, ...] | None = None
    distinct: bool = False

    def admits(self, value: Any) -> bool:
        if self.choices is not None and value not in self.choices:
            return False
        if self.lo is not None and (value < self.lo or (self.lo_open and value == self.lo)):
            return False
        if self.hi is not None and (value > self.hi or (self.hi_open and value == self.hi)):
            return False
        return True

    def text(self) -> str:
        """`` in [lo, hi]``, `` in (lo, hi]``, `` >= lo``... ("" without bounds)."""
        lo, hi = _number(self.lo), _number(self.hi)
        if self.lo is not None and self.hi is not None:
            return f" in {'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f" {'>' if self.lo_open else '>='} {lo}"
        if self.hi is not None:
            return f" {'<' if self.hi_open else '<='} {hi}"
        return ""


def _number(x: float | None) -> str:
    """A bound as written in messages: whole numbers without a decimal point (60, not 60.0)."""
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return str(x)


def limits(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False,
           choices: Collection[Any] | None = None, distinct: bool = False) -> dict[str, Limits]:
    """Field metadata: the value (or each item of a tuple or list) must lie within these limits.

    Parameters
    ----------
    lo, hi : float, optional
        Bounds, included unless ``lo_open`` / ``hi_open``.
    choices : collection, optional
        The allowed values.
    distinct : bool
        Items of a tuple or list must differ.

    Returns
    -------
    dict
        For ``dataclasses.field(metadata=...)``.
    """
    return {_LIMITS: Limits(lo, hi, lo_open, hi_open, None if choices is None else tuple(choices), distinct)}


# ---------------------------------------------------------------------------------------------- one value


class _Mismatch(Exception):
    """Internal: the value does not fit the annotation."""


def _describe(hint: Any, lim: Limits | None, *, plural: bool = False) -> str:
    """What a value of ``hint`` within ``lim`` is, in words (``an integer in [1, 3200]``)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    bounds = lim.text() if lim is not None else ""
    if lim is not None and lim.choices is not None and origin not in (tuple, list):
        return "one of " + ", ".join(str(c) for c in lim.choices)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        return " or ".join(_describe(a, lim, plural=plural) for a in options)
    if origin is Literal:
        return "one of " + ", ".join(str(c) for c in args)
    if origin in (tuple, list):
        distinct = "distinct " if lim is not None and lim.distinct else ""
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(set(args)) == 1:
                count = _COUNTS.get(len(args), str(len(args)))
                return f"{count} {distinct}{_describe(args[0], lim, plural=True)}"
            return "[" + ", ".join(_describe(a, None) for a in args) + "]"
        item = args[0] if args else Any
        return f"a list of {distinct}{_describe(item, lim, plural=True)}"
    if origin is dict or hint is dict:
        return "a table"
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return f"a table of {hint.__name__}"
    names = {bool: ("true or false", "booleans"), int: ("an integer", "integers"), float: ("a number", "numbers"),
             str: ("a string", "strings")}
    if hint in names:
        word = names[hint][1 if plural else 0]
        return word + (bounds if hint is not bool else "")
    return "anything" if hint is Any else getattr(hint, "__name__", str(hint))


def _coerce(hint: Any, value: Any, lim: Limits | None, where: str, prefix: str, error: type[Exception]) -> Any:
    """``value`` as ``hint`` wants it (lists to tuples, integers to floats), or raise _Mismatch."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None:
            if type(None) in args:
                return None
            raise _Mismatch
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(arg, value, lim, where, prefix, error)
            except _Mismatch:
                continue
        raise _Mismatch
    if origin is Literal:
        if any(type(value) is type(a) and value == a for a in args):
            return value
        raise _Mismatch
    if origin in (tuple, list):
        if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (list, tuple)):
            raise _Mismatch
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise _Mismatch
            items = [_coerce(a, v, lim, where, prefix, error) for a, v in zip(args, value)]
        else:
            item = args[0] if args else Any
            items = [_coerce(item, v, lim, where, prefix, error) for v in value]
        if lim is not None and lim.distinct and len(set(items)) != len(items):
            raise _Mismatch
        return tuple(items) if origin is tuple else items
    if origin is dict or hint is dict:
        if not isinstance(value, Mapping):
            raise _Mismatch
        if args:
            out = {}
            for k, v in value.items():
                if not isinstance(k, str):
                    raise _Mismatch
                out[k] = _coerce(args[1], v, None, where, prefix, error)
            return out
        return dict(value)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if isinstance(value, hint):
            return value
        if not isinstance(value, Mapping):
            raise _Mismatch
        return _load(hint, value, where=where, error=error, prefix=prefix)
    if hint is bool:
        if not isinstance(value, bool):
            raise _Mismatch
    elif hint is int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise _Mismatch
        value = int(value)
    elif hint is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise _Mismatch
        value = float(value)
        if not math.isfinite(value):
            raise _Mismatch
    elif hint is str:
        if not isinstance(value, str):
            raise _Mismatch
    elif isinstance(hint, type):
        if not isinstance(value, hint):
            raise _Mismatch
    if lim is not None and not lim.admits(value):
        raise _Mismatch
    return value


# ---------------------------------------------------------------------------------------------- a dataclass


@dataclass(frozen=True)
class _Field:
    name: str
    hint: Any
    limits: Limits | None
    required: bool


_SPECS: dict[type, dict[str, _Field]] = {}


def _spec(cls: type) -> dict[str, _Field]:
    """The loadable fields of a dataclass (read once per class)."""
    spec = _SPECS.get(cls)
    if spec is None:
        hints = typing.get_type_hints(cls)
        spec = _SPECS[cls] = {
            f.name: _Field(f.name, hints[f.name], f.metadata.get(_LIMITS),
                           f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
            for f in dataclasses.fields(cls) if f.init
        }
    return spec


def _where(source: str | None, section: str | None) -> str:
    """``source: section `` (each part when given), the prefix of a message."""
    text = f"{source}: " if source else ""
    return text + (f"{section} " if section else "")


def check_value(cls: type, key: str, value: Any, *, where: str = "", error: type[Exception] = LoadError,
                prefix: str = "") -> Any:
    """``value`` checked and normalised for field ``key`` of ``cls``; raises ``error`` naming the key.

    ``where`` is the message prefix (``"scan.toml: [fit] "``), ``prefix`` the dotted path of a
    nested table (``"inner."``).
    """
    f = _spec(cls)[key]
    try:
        return _coerce(f.hint, value, f.limits, where, f"{prefix}{key}.", error)
    except _Mismatch:
        raise error(f"{where}{prefix}{key}: expected {_describe(f.hint, f.limits)}, got {value!r}") from None


def check_fields(obj: Any, *, error: type[Exception] = LoadError, skip: Collection[str] = ()) -> None:
    """Check every field of a dataclass instance (call it from ``__post_init__``) and normalise it.

    Values are replaced by their normal form (a list by a tuple where the field is a tuple, an
    integer by a float where it is a float), also on frozen instances.
    """
    for name in _spec(type(obj)):
        if name in skip:
            continue
        value = getattr(obj, name)
        checked = check_value(type(obj), name, value, error=error)
        if checked is not value:
            object.__setattr__(obj, name, checked)


def _load(cls: type[T], data: Any, *, where: str, error: type[Exception], skip: Collection[str] = (),
          prefix: str = "") -> T:
    if not isinstance(data, Mapping):
        raise error(f"{where}{prefix[:-1] + ': ' if prefix else ''}expected a table, got {type(data).__name__}")
    spec = {name: f for name, f in _spec(cls).items() if name not in skip}
    for key in data:
        if key not in spec:
            raise error(f"{where}unknown key {prefix + str(key)!r}; expected one of {', '.join(prefix + n for n in spec)}")
    for name, f in spec.items():
        if f.required and name not in data:
            raise error(f"{where}{prefix}{name}: missing (expected {_describe(f.hint, f.limits)})")
    values = {key: check_value(cls, key, value, where=where, error=error, prefix=prefix) for key, value in data.items()}
    try:
        return cls(**values)
    except ValueError as exc:  # a check across fields in __post_init__ (stage errors are ValueErrors)
        message = str(exc)
        raise error(message if where and message.startswith(where) else f"{where}{prefix}{message}") from None


def load(cls: type[T], data: Any, *, source: str | None = None, section: str | None = None,
         error: type[Exception] = LoadError, skip: Collection[str] = ()) -> T:
    """A dataclass instance from a mapping, strictly.

    Parameters
    ----------
    cls : dataclass type
        What to build (frozen dataclasses included).
    data : mapping
        Field names to values (a TOML table, a JSON object).
    source : str, optional
        Where the mapping came from (a file, ``file:line``), for messages.
    section : str, optional
        The mapping's name within the source (``[fit]``, ``event``), for messages.
    error : exception type
        Raised for every problem, with one line naming source, section and key.
    skip : collection of str
        Fields that may not be given (in-memory only); they keep their defaults.

    Returns
    -------
    cls
    """
    return _load(cls, data, where=_where(source, section), error=error, skip=skip)


def dump(obj: Any) -> dict[str, Any]:
    """The fields of a dataclass instance as plain TOML/JSON values: tuples as lists, nested
    dataclasses as tables, ``None`` fields left out (TOML has no null); the inverse of :func:`load`."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = _plain(getattr(obj, f.name))
        if value is not None:
            out[f.name] = value
    return out


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dump(value)
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value
