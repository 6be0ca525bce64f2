"""Config dataclasses to and from JSON, driven by the classes' type hints.

:func:`to_json` writes a config as plain JSON values; :func:`from_json` checks JSON
data against a type (``typing.get_type_hints``) and builds the value, with errors
that name the path (``config.calibration.depth_steps``) and what was expected.
:func:`fields_count` and :func:`config_classes` describe a config tree.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import numbers
import types
import typing

import numpy as np

__all__ = ["to_json", "from_json", "fields_count", "config_classes"]

_PAIR = tuple[str, float]
_SCALARS = {  # type: (whether a JSON value is one, what is expected)
    bool: (lambda d: isinstance(d, bool), "true or false"),
    int: (lambda d: isinstance(d, numbers.Integral) and not isinstance(d, bool), "a whole number"),
    float: (lambda d: isinstance(d, numbers.Real) and not isinstance(d, bool), "a number"),
    str: (lambda d: isinstance(d, str), "a string"),
}


@functools.cache
def _hints(cls: type) -> dict[str, object]:
    return typing.get_type_hints(cls)


def _init_fields(cls: type) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if f.init]


def _union_args(tp) -> tuple | None:
    """The members of ``A | B`` / ``Optional[A]``, else None."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return typing.get_args(tp)
    return None


def _is_pairs(tp) -> bool:
    """``tuple[tuple[str, float], ...]``: (name, value) pairs, a JSON object."""
    return typing.get_origin(tp) is tuple and typing.get_args(tp) == (_PAIR, ...)


def _is_config(tp) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _type_name(tp) -> str:
    return tp.__name__ if isinstance(tp, type) else str(tp).replace("typing.", "")


def _show(data) -> str:
    text = repr(data)
    return text if len(text) <= 80 else text[:77] + "..."




def to_json(obj, where: str = "config"):
    """The JSON-ready form (dict/list/str/int/float/bool/None) of ``obj``, a config
    dataclass instance (or any value built of them): dataclasses become objects of
    their fields in field order, tuples lists, Enums their values, NumPy values Python
    numbers; a ``tuple[tuple[str, float], ...]`` field becomes an object {name: value}.
    A non-finite float raises ValueError naming its path."""
    return _dump(obj, None, where)


def _elem_hint(tp, i: int):
    """The type of item ``i`` of a tuple of type ``tp`` (or of a union's tuple member)."""
    args = next((typing.get_args(t) for t in _union_args(tp) or (tp,) if typing.get_origin(t) is tuple), ())
    return args[0] if args[1:] == (...,) else (args[i] if i < len(args) else None)


def _dump(value, tp, where: str):
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        hints = _hints(type(value))
        return {f.name: _dump(getattr(value, f.name), hints.get(f.name), f"{where}.{f.name}")
                for f in _init_fields(type(value))}
    if isinstance(value, enum.Enum):
        return _dump(value.value, None, where)
    if isinstance(value, np.ndarray | np.generic):
        return _dump(value.tolist(), tp, where)
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        if not math.isfinite(value):
            raise ValueError(f"{where} must be a finite number to be written as JSON, got {value!r}")
        return float(value)
    if isinstance(value, dict):
        return {str(k): _dump(v, None, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list | tuple):
        pairs = any(_is_pairs(t) for t in _union_args(tp) or (tp,))
        if pairs and all(isinstance(p, tuple | list) and len(p) == 2 and isinstance(p[0], str) for p in value):
            if len({k for k, _ in value}) != len(value):
                raise ValueError(f"{where} names a setting twice, got {_show(value)}")
            return {k: _dump(v, float, f"{where}.{k}") for k, v in value}
        return [_dump(v, _elem_hint(tp, i), f"{where}[{i}]") for i, v in enumerate(value)]
    raise ValueError(f"{where}: cannot write a {type(value).__name__} as JSON, got {_show(value)}")




def from_json(tp, data, where: str = "config"):
    """A value of type ``tp`` built from JSON ``data``, checked against ``tp``.

    Dataclasses come from objects of their fields (missing fields take their defaults,
    unknown ones are errors, ``__post_init__`` runs); unions of dataclasses that each
    declare ``kind: Literal[...]`` are chosen by the object's "kind".  A value that is
    already of the target type passes through.  Errors are ValueError naming the path
    (``where`` is its root)."""
    if tp is typing.Any or tp is object:
        return data
    members = _union_args(tp)
    if members is not None:
        return _union(members, data, where)
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        for choice in typing.get_args(tp):
            if data == choice and type(data) is type(choice):
                return choice
        raise ValueError(f"{where} must be one of {', '.join(map(repr, typing.get_args(tp)))}, got {_show(data)}")
    if origin is tuple:
        return _tuple(tp, data, where)
    if origin is list:
        if not isinstance(data, list | tuple):
            raise ValueError(f"{where} must be a list, got {_show(data)}")
        return [from_json(typing.get_args(tp)[0], v, f"{where}[{i}]") for i, v in enumerate(data)]
    if tp in _SCALARS:
        accepts, what = _SCALARS[tp]
        if not accepts(data):
            raise ValueError(f"{where} must be {what}, got {_show(data)}")
        if tp is float and not math.isfinite(data):
            raise ValueError(f"{where} must be a finite number, got {_show(data)}")
        return tp(data)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return _enum(tp, data, where)
    if _is_config(tp):
        return _config(tp, data, where)
    if isinstance(tp, type) and isinstance(data, tp):
        return data
    raise ValueError(f"{where} must be a {_type_name(tp)}, got {_show(data)}")


def _enum(tp: type[enum.Enum], data, where: str):
    if isinstance(data, tp):
        return data
    for member in tp:
        if data == member.value and type(data) is type(member.value):
            return member
    if isinstance(data, str) and data in tp.__members__:
        return tp[data]
    choices = ", ".join(repr(m.value) for m in tp)
    raise ValueError(f"{where} must be one of {choices} ({tp.__name__}), got {_show(data)}")


def _tuple(tp, data, where: str) -> tuple:
    args = typing.get_args(tp)
    if isinstance(data, dict) and _is_pairs(tp):
        return tuple((k, from_json(float, v, f"{where}.{k}")) for k, v in data.items())
    if not isinstance(data, list | tuple):
        what = "an object {name: number} or a list of [name, number] pairs" if _is_pairs(tp) else "a list"
        raise ValueError(f"{where} must be {what}, got {_show(data)}")
    if len(args) == 2 and args[1] is ...:
        return tuple(from_json(args[0], v, f"{where}[{i}]") for i, v in enumerate(data))
    if len(data) != len(args):
        raise ValueError(f"{where} must be a list of {len(args)} items, got {len(data)}: {_show(data)}")
    return tuple(from_json(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, data)))


def _config(cls: type, data, where: str):
    if isinstance(data, cls):
        return data
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be an object of {cls.__name__} fields, got {_show(data)}")
    fields = {f.name: f for f in _init_fields(cls)}
    unknown = sorted(map(str, set(data) - set(fields)))
    if unknown:
        raise ValueError(f"{where}: unknown setting(s) {', '.join(unknown)} for {cls.__name__}; "
                         f"known: {', '.join(sorted(fields))}")
    missing = [n for n, f in fields.items() if n not in data and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ValueError(f"{where}: missing setting(s) {', '.join(missing)} for {cls.__name__}")
    hints = _hints(cls)
    kwargs = {k: from_json(hints[k], v, f"{where}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: {e}") from None


def _kind(cls) -> object | None:
    """The value of a dataclass's ``kind: Literal[value]`` field, else None."""
    if not _is_config(cls):
        return None
    args = typing.get_args(_hints(cls).get("kind"))
    return args[0] if len(args) == 1 else None


def _fits(tp, data) -> bool:
    """Whether JSON ``data`` has the shape of ``tp`` (to choose a union's member)."""
    if typing.get_origin(tp) is tuple:
        return isinstance(data, list | tuple) or (isinstance(data, dict) and _is_pairs(tp))
    if tp in _SCALARS:
        return _SCALARS[tp][0](data)
    if _is_config(tp):
        return isinstance(data, dict | tp)
    return True  # Literal, Enum, list, anything else: let it try


def _union(members: tuple, data, where: str):
    optional = type(None) in members
    if data is None and optional:
        return None
    members = tuple(m for m in members if m is not type(None))
    for m in members:  # instances pass through
        if (_is_config(m) or (isinstance(m, type) and issubclass(m, enum.Enum))) and isinstance(data, m):
            return data
    kinds = {_kind(m): m for m in members}
    if len(members) > 1 and None not in kinds and len(kinds) == len(members):  # kind-discriminated
        choices = ", ".join(f"{k!r} ({m.__name__})" for k, m in kinds.items())
        if not isinstance(data, dict):
            raise ValueError(f"{where} must be an object of the fields of one of {choices}, got {_show(data)}")
        if "kind" not in data:
            raise ValueError(f"{where} must say which settings it holds with \"kind\": one of {choices}")
        member = next((m for k, m in kinds.items() if k == data["kind"] and type(k) is type(data["kind"])), None)
        if member is None:
            raise ValueError(f"{where}.kind must be one of {choices}, got {_show(data['kind'])}")
        return _config(member, data, where)
    fitting = [m for m in members if _fits(m, data)]
    for m in fitting[:-1]:
        try:
            return from_json(m, data, where)
        except ValueError:
            pass
    if fitting:
        return from_json(fitting[-1], data, where)
    names = " or ".join(_type_name(m) for m in members) + (" or null" if optional else "")
    raise ValueError(f"{where} must be {names}, got {_show(data)}")




def _configs_in(tp) -> list[type]:
    """The dataclass types a field of type ``tp`` holds directly (itself or a union's)."""
    return [m for m in (_union_args(tp) or (tp,)) if _is_config(m)]


def _leaves(cls: type, stack: tuple = ()) -> set[tuple[str, ...]]:
    """The paths of ``cls``'s leaf fields through nested (and union) configs."""
    paths = set()
    for f in _init_fields(cls):
        nested = [c for c in _configs_in(_hints(cls)[f.name]) if c not in stack + (cls,)]
        if not nested:
            paths.add((f.name,))
        for c in nested:
            paths |= {(f.name,) + p for p in _leaves(c, stack + (cls,))}
    return paths


def fields_count(cls: type) -> int:
    """The number of leaf fields of config class ``cls``, counted through nested
    dataclass fields (a union of dataclasses: the union of its members' fields, by
    name; a field of any other type: 1)."""
    return len(_leaves(cls))


def config_classes(root: type) -> list[type]:
    """Every dataclass type reachable from ``root``'s type hints (through nested
    fields, unions, tuples), ``root`` first, depth-first in field order."""
    found: list[type] = []

    def walk(tp):
        if _is_config(tp):
            if tp in found:
                return
            found.append(tp)
            for f in _init_fields(tp):
                walk(_hints(tp)[f.name])
        if typing.get_origin(tp) is not typing.Literal:
            for arg in typing.get_args(tp):
                walk(arg)

    walk(root)
    return found
