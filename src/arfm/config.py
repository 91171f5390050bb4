"""Frozen, nested dataclass configs <-> command-line options and JSON (docs/design.md).

A config is a frozen dataclass whose fields are documented by a string literal right below them
(an attribute docstring). ``add_arguments`` turns every leaf field of a nested config into an
option ``--section.field`` whose ``--help`` text is that docstring; ``apply_arguments`` returns a
copy of a config with the options the user gave. ``to_dict`` / ``from_dict`` round-trip a config
through JSON, refusing unknown keys so a typo in a saved config cannot pass silently.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import itertools
import textwrap
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


@functools.cache
def check_unique(values, option: str) -> None:
    """Raise ValueError naming the first value ``values`` holds twice (a comma-separated option
    whose repeats would train or evaluate the same unit twice)."""
    seen = set()
    for value in values:
        if value in seen:
            raise ValueError(f"{option}: {value} is given twice; give each once")
        seen.add(value)


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass (and of its dataclass bases)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass) or klass is object:
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(source).body[0].body  # type: ignore[attr-defined]
        for node, nxt in itertools.pairwise(body):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _resolved_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_config(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _kind(tp: Any) -> str:
    """What a value of a leaf type is, in words (for a union's error)."""
    if typing.get_origin(tp) is typing.Literal:
        return " or ".join(str(a) for a in typing.get_args(tp))
    return {int: "a whole number", float: "a number", str: "text", bool: "true or false"}.get(
        tp, str(tp)
    )


def leaf_parser(tp: Any):
    """A function str -> value for a leaf field type, and a metavar."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        rest = tuple(a for a in args if a is not type(None))
        parse, metavar = leaf_parser(rest[0] if len(rest) == 1 else typing.Union[rest])  # noqa: UP007

        def parse_optional(text: str):
            if text.lower() in ("none", "null", ""):
                return None
            try:
                return parse(text)
            except argparse.ArgumentTypeError as err:
                raise argparse.ArgumentTypeError(f"{err} or none") from None

        return parse_optional, metavar
    if origin in (typing.Union, types.UnionType):  # e.g. float | Literal["auto"]: first that parses
        members = [leaf_parser(a) for a in args]
        kinds = " or ".join(_kind(a) for a in args)

        def parse_union(text: str):
            for parse, _ in members:
                try:
                    return parse(text)
                except (ValueError, argparse.ArgumentTypeError):
                    continue
            raise argparse.ArgumentTypeError(f"{text!r} is not {kinds}")

        return parse_union, "|".join(m for _, m in members)
    if origin is typing.Literal:
        choices = [str(a) for a in args]

        def parse_choice(text: str):
            if text not in choices:
                raise argparse.ArgumentTypeError(f"{text!r} is not one of {', '.join(choices)}")
            return next(a for a in args if str(a) == text)

        return parse_choice, "{" + ",".join(choices) + "}"
    if origin is tuple:
        item = args[0] if args else str
        parse_item, _ = leaf_parser(item)

        def parse_tuple(text: str):
            try:
                return tuple(parse_item(p.strip()) for p in text.split(",") if p.strip())
            except (ValueError, argparse.ArgumentTypeError) as err:
                kind = getattr(item, "__name__", str(item))
                raise argparse.ArgumentTypeError(
                    f"{text!r} is not a comma-separated list of {kind} values, e.g. "
                    f"{'0,1,2' if item is int else 'a,b'} ({err})"
                ) from None

        return parse_tuple, "A,B,..."
    if tp is bool:

        def parse_bool(text: str):
            low = text.lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise argparse.ArgumentTypeError(f"{text!r} is not a boolean (true/false)")

        return parse_bool, "BOOL"
    if tp in (int, float, str):
        return tp, tp.__name__.upper()
    raise TypeError(f"unsupported config field type {tp!r}")


def comma_list(text: str) -> tuple[str, ...]:
    """``"a,b"`` -> ``("a", "b")``, blanks dropped: how every tuple option is spelled."""
    return leaf_parser(tuple[str, ...])[0](text)


def field_parser(cls: type, name: str):
    """The str -> value parser of one field of a config class (for hand-built options)."""
    return leaf_parser(_resolved_types(cls)[name])[0]


def iter_leaves(cls: type, prefix: str = ""):
    """(dotted name, type, doc) of every leaf field of a nested config class."""
    hints = _resolved_types(cls)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        name = f"{prefix}{f.name}"
        if _is_config(tp):
            yield from iter_leaves(tp, name + ".")
        else:
            yield name, tp, docs.get(f.name, "")


def add_arguments(
    parser: argparse.ArgumentParser,
    cls: type,
    defaults: object | None = None,
    skip=(),
    required=(),
    extra_help: dict[str, str] | None = None,
    aliases: dict[str, str] | None = None,
    no_default=(),
    positional=(),
    only=None,
) -> None:
    """Add ``--a.b.c`` options for every leaf field of ``cls`` (default: keep the config's), or for
    the fields named in ``only`` (a command may show some first, in a group of their own).

    The help text is the field's docstring (plus ``extra_help[name]``, e.g. the choices). A
    boolean option may be given without a value (``--overwrite`` is ``--overwrite true``).
    ``required`` names fields without a default that must be given; ``aliases`` maps further
    option strings (a shorter or LeRobot's spelling) to the field they set; ``no_default`` names fields
    whose default --help does not show (one that the command fills in otherwise);
    ``positional`` fields are given without a flag, in that order (``arfm lerobot-plugin SRC DST``).
    """
    extra_help = extra_help or {}
    more: dict[str, list[str]] = {}
    for flag, name in (aliases or {}).items():
        more.setdefault(name, []).append(flag)
    for name, tp, doc in iter_leaves(cls):
        if name in skip or (only is not None and name not in only):
            continue
        parse, metavar = leaf_parser(tp)
        help_text = " ".join(t for t in (doc, extra_help.get(name, "")) if t)
        with_default = name not in (*required, *no_default, *positional)
        if defaults is not None and with_default:
            help_text += f" (default: {shown(get_path(defaults, name))})"
        flag = {"nargs": "?", "const": True} if tp is bool else {}
        if name in positional:  # optional on the parser; the command says what it needs
            parser.add_argument(
                name,
                type=parse,
                nargs="?",
                default=argparse.SUPPRESS,
                metavar=name.upper(),
                help=help_text.replace("%", "%%"),
            )
            continue
        parser.add_argument(
            f"--{name}",
            *more.get(name, ()),
            dest=name,
            type=parse,
            metavar=metavar,
            default=argparse.SUPPRESS,
            required=name in required,
            help=help_text.replace("%", "%%"),
            **flag,
        )


def shown(value: Any) -> str:
    """A value as --help shows it (a tuple comma-separated, an empty one as none)."""
    if isinstance(value, tuple):
        return ",".join(map(str, value)) or "none"
    return str(value)


def build[T](cls: type[T], args: argparse.Namespace, defaults: dict[str, Any] | None = None) -> T:
    """A config of class ``cls`` from the options in ``args`` (those :func:`add_arguments` made),
    the other fields from ``defaults`` (dotted names) or the class's own defaults. Its
    ``__post_init__`` validates the result, so a bad value fails here with its own message."""
    values = dict(defaults or {})
    for name, _, _ in iter_leaves(cls):
        if hasattr(args, name):
            values[name] = getattr(args, name)
    nested: dict[str, Any] = {}
    for name, value in values.items():
        head, _, rest = name.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            nested[head] = value
    hints = _resolved_types(cls)
    kwargs = {}
    for key, value in nested.items():
        if isinstance(value, dict) and _is_config(hints.get(key)):
            sub = argparse.Namespace(**value)
            kwargs[key] = build(hints[key], sub)
        else:
            kwargs[key] = value
    return cls(**kwargs)


def get_path(config: object, dotted: str) -> Any:
    for part in dotted.split("."):
        config = getattr(config, part)
    return config


def replace_path[T](config: T, dotted: str, value: Any) -> T:
    """A copy of a nested frozen config with one leaf replaced (validated again on the way up)."""
    head, _, rest = dotted.partition(".")
    if not rest:
        return dataclasses.replace(config, **{head: value})  # type: ignore[type-var]
    return dataclasses.replace(config, **{head: replace_path(getattr(config, head), rest, value)})  # type: ignore[type-var]


def apply_arguments[T](config: T, args: argparse.Namespace) -> T:
    """The config with every ``--a.b.c`` option present in ``args`` applied."""
    for name, _, _ in iter_leaves(type(config)):
        if hasattr(args, name):
            config = replace_path(config, name, getattr(args, name))
    return config


def flatten(config: object) -> dict[str, Any]:
    """{dotted name: value} of every leaf of a nested config (for messages that name options)."""
    return {name: get_path(config, name) for name, _, _ in iter_leaves(type(config))}


def differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    """The dotted keys in which two nested dicts differ (a key missing on one side differs)."""
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            out += differences(x, y, f"{prefix}{key}.")
        elif x != y:
            out.append(f"{prefix}{key}")
    return out


def to_dict(config: object) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):  # type: ignore[arg-type]
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = to_dict(value)
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


def from_dict[T](cls: type[T], data: dict[str, Any]) -> T:
    """Build a nested config from ``to_dict`` output; unknown keys, a section that is no JSON
    object and a value of the wrong kind raise ValueError."""
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__}: expected a JSON object, got {type(data).__name__}")
    hints = _resolved_types(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields: {', '.join(unknown)}")
    kwargs = {}
    for name, value in data.items():
        tp = hints[name]
        if _is_config(tp):
            kwargs[name] = from_dict(tp, value)
        elif typing.get_origin(tp) is tuple:
            if not isinstance(value, list | tuple):
                raise ValueError(f"{cls.__name__}.{name}: expected a list, got {value!r}")
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    try:
        return cls(**kwargs)
    except TypeError as err:  # a value of another kind than the field's, met by a check
        raise ValueError(f"{cls.__name__}: {err}") from None
