"""Click options generated from the stage configs (``heritage3d.core.config``), ``--config``
files, and the shared ``-w/--workspace`` option.

``@configured(FuseConfig)`` gives a command one option per config field (``--part-share``
for ``part_share``; booleans as ``--views/--no-views``; a section field of a nested
config, as in ``run``, as ``--fuse.part-share``), the field's doc as the help text,
and ``--config FILE.yaml``. The command receives ``conf``: the file's values, then the
options given on the command line over them, checked by the config class (an instance of it).
"""
from __future__ import annotations

import dataclasses
import functools
import typing
from pathlib import Path
from typing import Literal

import click

from ..core.config import Config, _is_union, default_of, doc_of, read_config_file
from ..core.lock import workspace_lock

COMMANDS: list = []  # this module adds no command


def _param(prefix: str, name: str) -> str:
    return f"{prefix.replace('.', '__')}__{name}" if prefix else f"opt__{name}"


def _click_type(tp):
    """(click type, is_bool) for an annotation; None when the CLI cannot set it."""
    args = typing.get_args(tp)
    if _is_union(tp):
        members = [a for a in args if a is not type(None)]
        if len(members) == 1:
            return _click_type(members[0])
        return click.STRING, False  # e.g. bool | "auto": coerced by the config
    if typing.get_origin(tp) is Literal:  # checked by the config: a one-line error, not a usage screen
        return click.STRING, False
    if tp is bool:
        return None, True
    if tp in (int, float, str):
        return {int: click.INT, float: click.FLOAT, str: click.STRING}[tp], False
    if typing.get_origin(tp) in (list, tuple):
        return click.STRING, False  # comma-separated
    return None, False  # dict, Any: only in --config files


def _is_list(tp) -> bool:
    """Whether the CLI gives ``tp`` as a list (list or tuple, also inside a union with None)."""
    members = [a for a in typing.get_args(tp) if a is not type(None)] if _is_union(tp) else [tp]
    return len(members) == 1 and typing.get_origin(members[0]) in (list, tuple)


def _joined(values: tuple[str, ...]) -> list[str] | None:
    """A repeatable option's values, each also split at commas; None when not given."""
    out = [v.strip() for value in values for v in str(value).split(",") if v.strip()]
    return out if values else None


def _help(f: dataclasses.Field) -> str:
    """The field's doc, and its default unless None (the doc then says what happens)."""
    default = default_of(f)
    if default is None or default in ((), []) or f.metadata.get("cli") == "flag":
        return doc_of(f)
    shown = ",".join(map(str, default)) if isinstance(default, (list, tuple)) else default
    return f"{doc_of(f)} [default: {shown}]"


def _metavar(tp) -> str | None:
    """[a|b] for a Literal (also inside a union with None), else click's own."""
    args = [a for a in typing.get_args(tp) if a is not type(None)] if _is_union(tp) else [tp]
    if len(args) == 1 and typing.get_origin(args[0]) is Literal:
        return "[" + "|".join(map(str, typing.get_args(args[0]))) + "]"
    return None


def cli_fields(cls: type[Config], prefix: str = "", with_types: bool = False):
    """(option prefix, field, click type, is_bool[, annotation]) of every field the CLI
    sets, sections expanded (``run``'s ``fuse.part_share``)."""
    hints = cls.type_hints()
    for f in cls.config_fields():
        tp = hints[f.name]
        if isinstance(tp, type) and issubclass(tp, Config):
            # cli="flat": the section's options stand beside its parent's (fuse's index options)
            inner = prefix if f.metadata.get("cli") == "flat" else f"{prefix}{f.name}."
            yield from cli_fields(tp, inner, with_types)
            continue
        if f.metadata.get("cli", True) is False:
            continue
        ctype, is_bool = _click_type(tp)
        is_bool = is_bool or f.metadata.get("cli") == "flag"
        if ctype is None and not is_bool:
            continue
        yield (prefix, f, ctype, is_bool, tp) if with_types else (prefix, f, ctype, is_bool)


def option_name(prefix: str, f: dataclasses.Field) -> str:
    """``--part-share`` for field ``part_share`` (``--fuse.part-share`` in a section)."""
    return "--" + prefix + (f.metadata.get("option") or f.name).replace("_", "-")


def _options(cls: type[Config], exclude: tuple[str, ...]):
    params = []
    for prefix, f, ctype, is_bool, tp in cli_fields(cls, with_types=True):
        if prefix + f.name in exclude:
            continue
        name, dest = option_name(prefix, f), _param(prefix.rstrip("."), f.name)
        if f.metadata.get("cli") == "flag":  # --overwrite: nothing to negate
            params.append(click.option(name, dest, is_flag=True, default=None, help=_help(f)))
        elif is_bool:
            negated = "--" + prefix + "no-" + name[2 + len(prefix):]
            params.append(click.option(f"{name}/{negated}", dest, default=None, help=_help(f)))
        elif _is_list(tp):  # repeatable and comma-separated: --format ply,las or --format ply --format las
            params.append(click.option(name, dest, type=ctype, multiple=True, default=None, help=_help(f)))
        else:
            params.append(click.option(name, dest, type=ctype, default=None, help=_help(f), metavar=_metavar(tp)))
    return params


def _nest(flat: dict[str, object]) -> dict:
    """{'fuse.part_share': v} -> {'fuse': {'part_share': v}}."""
    out: dict = {}
    for key, v in flat.items():
        *sections, name = key.split(".")
        d = out
        for s in sections:
            d = d.setdefault(s, {})
        d[name] = v
    return out


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_conf(cls: type[Config], config_file: Path | None, given: dict) -> Config:
    """The effective config of a command: ``config_file``'s mapping (checked alone first,
    so that a misspelt key there is an error naming the file), then ``given`` (the
    options on the command line, nested for sections) over it."""
    data = {}
    if config_file is not None:
        data = read_config_file(config_file)
        cls.from_dict(data, where=str(config_file))
    return cls.from_dict(_merge(data, given))


def configured(cls: type[Config], exclude: tuple[str, ...] = ()):
    """Decorator: ``--config`` and the generated options of ``cls`` (minus ``exclude``,
    the fields a command sets itself); the command gets ``conf`` (a checked ``cls`` instance)."""
    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            flat = {}
            for prefix, f, _, _ in cli_fields(cls):
                dest = _param(prefix.rstrip("."), f.name)
                if dest not in kwargs:
                    continue
                value = kwargs.pop(dest)
                if isinstance(value, tuple):  # a repeatable (list) option
                    value = _joined(value)
                if value is not None:
                    flat[prefix + f.name] = value
            kwargs["conf"] = load_conf(cls, kwargs.pop("config_file"), _nest(flat))
            return fn(*args, **kwargs)

        wrapper.config_class = cls
        wrapper.config_exclude = tuple(exclude)
        cmd = wrapper
        for p in reversed(_options(cls, exclude)):
            cmd = p(cmd)
        cmd = click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                           default=None, help=f"YAML file of {cls.name} options (keys as the options below, "
                                              "with _ for -); options on the command line override it.")(cmd)
        return cmd
    return decorate


def workspace_option(help: str = "Workspace folder.", exists: bool = True, lock: bool = True):
    """``-w/--workspace``: the command gets ``workspace`` (a Path) and, with ``lock``, runs
    holding its writer lock (:mod:`heritage3d.core.lock`: a second command on it is refused)."""
    ptype = click.Path(exists=exists, file_okay=False, path_type=Path)

    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(*args, workspace, **kwargs):
            if workspace is None:
                raise click.UsageError("Missing option '-w' / '--workspace'.")
            if not lock:
                return fn(*args, workspace=workspace, **kwargs)
            with workspace_lock(workspace, click.get_current_context().info_name):
                return fn(*args, workspace=workspace, **kwargs)

        return click.option("-w", "--workspace", "workspace", type=ptype, default=None, help=help)(wrapper)
    return decorate
