"""Typed stage configs: one dataclass per stage, the single source of its options.

A stage declares its options once::

    class FuseConfig(Config, name="fuse"):
        method: Literal["vote", "naive"] = setting("vote", "vote: occlusion-aware voting; naive: ...")

and gets from :class:`Config`: :meth:`~Config.from_dict` (what a stage's ``main`` calls
on the ``cfg`` it is given: an instance passes, a mapping or None becomes one; unknown
keys are one-line errors naming them and listing the known ones; values are
type-checked and coerced), :meth:`~Config.to_dict` and :meth:`~Config.digest` (the
sha256 that reruns compare).
``heritage3d.cli.options`` generates the click options from the fields, with each
field's doc as the help text, so the CLI and the config cannot drift apart.

Fields whose type is another :class:`Config` are sections (``run``'s per-stage confs).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import types
import typing
from dataclasses import MISSING, dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

from .errors import InputError


def setting(default, doc: str, *, cli: bool | str = True, option: str | None = None, rerun: bool = True):
    """A config field: ``default``, its ``doc`` (the CLI help), ``cli=False`` for options
    that only a ``--config`` file sets (tuning constants), ``cli="flag"`` for a flag-only
    boolean, ``option`` the option's name when not the field's (``format`` for
    ``formats``), and ``rerun=False`` for options that change how fast, not what, a
    stage computes (threads, device): reruns do not compare them."""
    meta = {"doc": doc, "cli": cli, "option": option, "rerun": rerun}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: json.loads(json.dumps(d)), metadata=meta)
    if isinstance(default, type) and issubclass(default, Config):
        return field(default_factory=default, metadata=meta)
    return field(default=default, metadata=meta)


def _plain(value):
    """JSON-able form of a value (paths as str, tuples as lists)."""
    if isinstance(value, Config):
        return value.to_dict()
    if isinstance(value, os.PathLike):
        return str(value)
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    return value


def digest(data) -> str:
    """sha256 of the canonical JSON of ``data`` (sorted keys): equal configs, equal digests."""
    return hashlib.sha256(json.dumps(_plain(data), sort_keys=True, default=str).encode()).hexdigest()


def changed_keys(old: dict, new: dict, prefix: str = "") -> list[str]:
    """``key (old -> new)`` for every key whose value differs, sections flattened as ``a.b``."""
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<unset>"), new.get(k, "<unset>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += changed_keys(a, b, f"{prefix}{k}.")
        elif _plain(a) != _plain(b):
            out.append(f"{prefix}{k} ({a!r} -> {b!r})")
    return out


_BOOL_WORDS = {"true": True, "yes": True, "on": True, "1": True,
               "false": False, "no": False, "off": False, "0": False}


def _args(tp) -> tuple:
    return typing.get_args(tp)


def _is_union(tp) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType)


def coerce(value, tp, where: str):
    """``value`` converted to the annotated type ``tp`` (bool, int, float, str, Literal,
    list[...], dict, unions, Any); a one-line InputError naming ``where`` otherwise."""
    def bad(expected: str):
        return InputError(f"{where}: expected {expected}, got {value!r}")

    if tp is Any:
        return value
    if _is_union(tp):
        members = _args(tp)
        if value is None and type(None) in members:
            return None
        errors = []
        for m in (m for m in members if m is not type(None)):
            try:
                return coerce(value, m, where)
            except InputError as exc:
                errors.append(str(exc).split(": expected ", 1)[-1].split(", got ")[0])
        raise bad(" or ".join(errors + (["null"] if type(None) in members else [])))
    origin = typing.get_origin(tp)
    if origin is Literal:
        choices = _args(tp)
        if any(value == c and type(value) is type(c) for c in choices):  # True is not 1
            return value
        raise bad("one of " + ", ".join(map(str, choices)))
    if origin in (list, tuple):
        if isinstance(value, str):  # from the command line: comma-separated
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise bad("a list")
        inner = (_args(tp) or (Any,))[0]
        return [coerce(v, inner, where) for v in value]
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise bad("a mapping")
        return dict(value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in _BOOL_WORDS:
            return _BOOL_WORDS[value.strip().lower()]
        raise bad("true or false")
    if tp is int:
        if isinstance(value, bool):
            raise bad("an integer")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        try:
            return int(str(value).strip())
        except ValueError:
            raise bad("an integer") from None
    if tp is float:
        if isinstance(value, bool):
            raise bad("a number")
        try:
            return float(value)
        except (TypeError, ValueError):
            raise bad("a number") from None
    if tp is str:
        if isinstance(value, os.PathLike):
            return str(value)
        if isinstance(value, str):
            return value
        raise bad("a string")
    if isinstance(tp, type) and issubclass(tp, Config):
        return tp.from_dict(value, where)
    raise TypeError(f"{where}: unsupported config type {tp!r}")


@typing.dataclass_transform(field_specifiers=(setting,))
class Config:
    """Base of the stage configs. A subclass is made a dataclass of its
    :func:`setting` fields; ``class FuseConfig(Config, name="fuse")`` names the stage
    (in messages and in run's --config). Override :meth:`check` for rules across
    fields or ranges."""

    name: ClassVar[str] = "config"

    def __init_subclass__(cls, name: str | None = None, **kwargs):
        super().__init_subclass__(**kwargs)
        if name is not None:
            cls.name = name
        dataclass(cls)

    @classmethod
    def type_hints(cls) -> dict[str, Any]:
        return typing.get_type_hints(cls)

    @classmethod
    def config_fields(cls) -> list[dataclasses.Field]:
        return list(dataclasses.fields(cls))

    @classmethod
    def option_names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def from_dict(cls, data, where: str | None = None):
        """An instance from a mapping (or None: the defaults; or an instance, checked
        again). Unknown keys, wrong types and failed :meth:`check` rules are one-line
        InputErrors prefixed with ``where`` (default: the stage name)."""
        where = where or cls.name
        if data is None:
            data = {}
        if isinstance(data, cls):
            data = data.to_dict()
        if not isinstance(data, dict):
            raise InputError(f"{where}: expected a mapping of option: value, got {type(data).__name__}")
        data = cls._gather_flat({str(k).replace("-", "_"): v for k, v in data.items()})
        known, flat = cls.option_names(), dict(cls.flat_sections())
        unknown = sorted(set(data) - set(known))
        if unknown:
            shown = [k for k in known if k not in flat] + [k for sec in flat.values() for k in sec.option_names()]
            raise InputError(f"{where}: unknown option(s) {', '.join(unknown)} (known: {', '.join(shown)})")
        hints = cls.type_hints()  # a flat section's options are named as the parent's
        values = {k: coerce(v, hints[k], where if k in flat else f"{where}: {k}")
                  for k, v in data.items() if k in known}
        obj = cls(**values)
        try:
            obj.check()
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
        return obj

    @classmethod
    def flat_sections(cls) -> list[tuple[str, type["Config"]]]:
        """(name, config class) of the sections marked ``cli="flat"``: their options stand
        beside their parent's, on the command line and in every mapping (fuse's index
        options: ``--no-meshes``, ``{"meshes": False}``); the two sets share no name."""
        hints = cls.type_hints()
        return [(f.name, hints[f.name]) for f in cls.config_fields() if f.metadata.get("cli") == "flat"]

    @classmethod
    def _gather_flat(cls, data: dict) -> dict:
        """``data`` with each flat section's keys moved into the section (a nested
        ``{"index": {...}}`` is read too)."""
        for name, section in cls.flat_sections():
            moved = {k: data.pop(k) for k in section.option_names() if k in data}
            if moved:
                inner = data.get(name) or {}
                inner = inner.to_dict() if isinstance(inner, Config) else inner
                data[name] = {**inner, **moved} if isinstance(inner, dict) else inner
        return data

    def check(self) -> None:
        """Rules beyond the types; raise InputError (the field name first) to refuse."""

    def to_dict(self) -> dict:
        """The options as a mapping (flat sections' options beside this config's own)."""
        out = {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}
        for name, _ in self.flat_sections():
            out = {**out.pop(name), **out}
        return out

    def digest(self) -> str:
        return digest(self.to_dict())

    @classmethod
    def outcome(cls, conf: dict) -> dict:
        """The keys of a resolved ``conf`` that decide a stage's output (``rerun=False``
        fields left out, sections recursed): what reruns compare and hash."""
        hints, out = cls.type_hints(), dict(conf)
        for _, section in cls.flat_sections():
            out = {k: v for k, v in out.items()
                   if not any(f.name == k and not f.metadata.get("rerun", True) for f in section.config_fields())}
        for f in cls.config_fields():
            tp = hints[f.name]
            if not f.metadata.get("rerun", True):
                out.pop(f.name, None)
            elif isinstance(tp, type) and issubclass(tp, Config) and isinstance(out.get(f.name), dict):
                out[f.name] = tp.outcome(out[f.name])
        return out


def doc_of(f: dataclasses.Field) -> str:
    return f.metadata.get("doc", "")


def default_of(f: dataclasses.Field):
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return None


def read_config_file(path: str | Path) -> dict:
    """A ``--config`` YAML file as a mapping (empty file: {}); one-line errors naming it."""
    from .io import read_yaml

    data = read_yaml(path, "a config file") or {}
    if not isinstance(data, dict):
        raise InputError(f"{path}: a config file must be a mapping of option: value")
    return data


__all__ = ["Config", "setting", "coerce", "digest", "changed_keys", "read_config_file", "doc_of", "default_of"]
