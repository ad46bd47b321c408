"""Command lines generated from the settings dataclasses: one source for names, defaults, help.

A trainer's settings are one dataclass (:class:`agents.mappo.MappoArgs`,
:class:`agents.train.TrainArgs`); its docstring's ``Attributes`` section is the help of each
field. :func:`add_options` turns the fields into ``--field-name`` flags of an argparse parser
(types and defaults from the dataclass), and :func:`from_namespace` turns the parsed options
back into the dataclass. ``python -m agents.mappo`` and ``swarm-cover train`` both build their
flags this way, so they cannot disagree (``tests/test_cli.py`` checks every field).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import types
import typing
from collections.abc import Iterable
from typing import Any

__all__ = ["add_options", "field_defaults", "field_help", "from_namespace", "json_object"]


def json_object(text: str) -> dict[str, Any]:
    """An argparse type: a JSON object (``--env '{"mission_time": 10}'``).

    Raises
    ------
    argparse.ArgumentTypeError
        If the text is not JSON or not an object.
    """
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not JSON: {exc}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {type(value).__name__}")
    return value


def field_help(cls: type) -> dict[str, str]:
    """``{field: help}`` from the class docstring's numpydoc ``Attributes`` section.

    A line of names (``epochs, minibatch_size``) is followed by its indented description,
    which becomes the help of each name on the line (reST roles and literals as plain text).
    """
    lines = (cls.__doc__ or "").splitlines()
    out: dict[str, str] = {}
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "Attributes") + 2
    except StopIteration:
        return out
    names: list[str] = []
    text: list[str] = []
    indent = None

    def flush() -> None:
        if names:
            words = _plain(" ".join(text).strip()).rstrip(".")
            for name in names:
                out[name] = words

    for line in lines[start:]:
        stripped = line.strip()
        if stripped and set(stripped) == {"-"}:  # the next section's underline
            break
        if not stripped:
            continue
        depth = len(line) - len(line.lstrip())
        if indent is None:
            indent = depth
        if depth == indent:
            if stripped in ("Raises", "Returns", "Notes", "Examples"):
                break
            flush()
            names, text = [n.strip() for n in stripped.split(",")], []
        else:
            text.append(stripped)
    flush()
    return out


def _plain(text: str) -> str:
    """Plain text from reST: ``:role:`~a.b.C``` -> ``C``, double backquotes dropped."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", lambda m: m.group(1).split(".")[-1], text)
    return text.replace("``", "")


def field_defaults(cls: type) -> dict[str, Any]:
    """``{field: default}`` of a dataclass (default factories called)."""
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _kind(annotation: Any) -> tuple[str, type | None]:
    """``(shape, element type)``: ``scalar``, ``optional``, ``tuple``, ``bool`` or ``dict``."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if annotation is bool:
        return "bool", bool
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        inner = next(a for a in args if a is not type(None))
        return "optional", inner
    if origin is tuple:
        return "tuple", args[0]
    if origin is dict or annotation is dict:
        return "dict", None
    return "scalar", annotation


def add_options(
    parser: argparse.ArgumentParser,
    cls: type,
    *,
    skip: Iterable[str] = (),
    none_defaults: bool = False,
    note: dict[str, str] | None = None,
    types_of: dict[str, Any] | None = None,
) -> list[str]:
    """Add a ``--field-name`` flag for every field of dataclass ``cls`` but ``skip``.

    Parameters
    ----------
    parser
        The parser (or subparser) to extend.
    cls
        The settings dataclass.
    skip
        Fields without a flag (positional arguments, fields set otherwise).
    none_defaults
        Give every flag the default None (a command shared by several dataclasses fills the
        chosen one's defaults afterwards); the help still states the dataclass's default.
    note
        Extra help per field, appended.
    types_of
        argparse types per field overriding the annotation's (e.g. range-checked ints).

    Returns
    -------
    list of str
        The fields that got a flag.
    """
    hints = typing.get_type_hints(cls)
    helps, defaults = field_help(cls), field_defaults(cls)
    skip, note, types_of = set(skip), note or {}, types_of or {}
    added = []
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        kind, element = _kind(hints[f.name])
        default = defaults.get(f.name)
        shown = list(default) if isinstance(default, tuple) else default
        text = helps.get(f.name, "")
        text = (text + f" (default {json.dumps(shown)})").strip()
        if f.name in note:
            text += "; " + note[f.name]
        text = text.replace("%", "%%")
        kwargs: dict[str, Any] = {"help": text, "dest": f.name}
        if kind == "bool":
            # a setting on by default needs a way off: --name / --no-name
            action = argparse.BooleanOptionalAction if default else "store_true"
            kwargs.update(action=action, default=None if none_defaults else default)
        elif kind == "tuple":
            kwargs.update(nargs="*", type=types_of.get(f.name, element), metavar=f.name.upper())
            kwargs["default"] = None if none_defaults else list(default)
        elif kind == "dict":
            kwargs.update(type=types_of.get(f.name, json_object), metavar="JSON")
            kwargs["default"] = None if none_defaults else default
        else:
            kwargs.update(type=types_of.get(f.name, element), metavar=f.name.upper())
            kwargs["default"] = None if none_defaults else default
        parser.add_argument(_flag(f.name), **kwargs)
        added.append(f.name)
    return added


def from_namespace(cls: type, values: dict[str, Any]) -> Any:
    """``cls(**values)`` with lists turned into tuples and None (not given) left out.

    Raises
    ------
    TypeError, ValueError
        As the dataclass's own checks.
    """
    names = {f.name for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in values.items():
        if name not in names or value is None:
            continue
        if _kind(hints[name])[0] == "tuple":
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)
