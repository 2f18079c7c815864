"""One configuration story for every command: a TOML or YAML file, ``--set`` overrides, typed validation.

Every stage of the method keeps its parameters in a frozen dataclass whose
defaults are the paper's values (``BuildConfig``, ``QueryConfig``, ...). A
config file holds one table per stage, nested as the dataclasses are::

    [build]
    seed = 0
    [build.clear_frame]
    window_after = 8
    [query]
    top_k = 5

``--set clear_frame.window_after=8`` (relative to the command's stage) or
``--set build.clear_frame.window_after=8`` overrides one field; the value is
read as a TOML value (``8``, ``0.5``, ``true``, ``"orb"``, ``["a", "b"]``) and
as a plain string when it is not one. Validation is pydantic's, on a model
mirrored from the dataclass: an unknown field, or a value of the wrong type,
is a one-line :class:`~abc_memory.errors.UserError` naming the field (and the
valid fields); the dataclass's own checks (``__post_init__``) run last.

Which stage has which dataclass is registered by each layer for itself
(:func:`register_stage`); ``robo-abc config defaults`` lists them all.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import tomllib
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from abc_memory.errors import UserError

#: stage name -> "module:Class" of its config dataclass (imported on demand, so registering is free)
STAGES: dict[str, str] = {}
#: stages whose fields are parameters of the paper's method (the rest are engineering: the grasp
#: executor, the server, the flows); an unlisted method field is one the paper leaves open
METHOD_STAGES: set[str] = set()


def register_stage(name: str, target: str, method: bool = False) -> None:
    """Make ``[name]`` a config table that validates as the dataclass ``target`` ("module:Class")."""
    STAGES[name] = target
    if method:
        METHOD_STAGES.add(name)


register_stage("build", "abc_memory.contact.config:BuildConfig", method=True)


def stage_class(name: str) -> type:
    import importlib

    if name not in STAGES:
        raise UserError(f"unknown config stage {name!r}; the stages are {', '.join(sorted(STAGES))}"
                        + ("" if "query" in STAGES else " (import runtime and flows first: they register theirs)"))
    module, _, cls = STAGES[name].partition(":")
    return getattr(importlib.import_module(module), cls)


# ---------------------------------------------------------------- reading files and --set
def read_config_file(path: str | Path) -> dict:
    """The tables of a TOML (``.toml``) or YAML (``.yaml``/``.yml``) config file; errors name the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UserError(f"cannot read config file {path}: {exc.strerror or exc}") from None
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise UserError(f"config file {path} is not valid YAML: {str(exc).splitlines()[0]}") from None
        data = {} if data is None else data
    elif path.suffix.lower() == ".toml":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise UserError(f"config file {path} is not valid TOML: {exc}") from None
    else:
        raise UserError(f"config file {path}: expected a .toml, .yaml or .yml file")
    if not isinstance(data, dict):
        raise UserError(f"config file {path}: expected tables of stages ([build], [query], ...)")
    for stage, table in data.items():
        if stage not in STAGES:
            raise UserError(f"config file {path}: unknown stage [{stage}]; the stages are "
                            f"{', '.join(sorted(STAGES))}")
        if not isinstance(table, dict):
            raise UserError(f"config file {path}: [{stage}] must be a table of fields")
    return data


def parse_set(item: str) -> tuple[list[str], Any]:
    """``"a.b=value"`` -> (["a", "b"], value), the value read as TOML or kept as a string."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise UserError(f"--set {item!r}: expected FIELD=VALUE, e.g. clear_frame.window_after=8")
    if raw.strip().lower() in ("none", "null"):
        return key.split("."), None  # TOML has no null: the one spelling for "no value" (a field typed X | None)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def _merge(base: dict, path: list[str], value: Any) -> None:
    for part in path[:-1]:
        nxt = base.get(part)
        if not isinstance(nxt, dict):
            nxt = base[part] = {}
        base = nxt
    base[path[-1]] = value


def overrides_for(stage: str, sets: Iterable[str] = (), file_data: Mapping | None = None,
                  primary: bool = True) -> dict:
    """The nested overrides of ``stage``: its table of the file, then each ``--set`` in order.

    A ``--set`` key may start with the stage's name (``build.seed=1``) or not (``seed=1``: the
    command's primary stage, the one ``primary`` is true for); one that names another stage is
    left to that stage.
    """
    data = copy.deepcopy(dict((file_data or {}).get(stage, {})))
    for item in sets:
        path, value = parse_set(item)
        if path[0] in STAGES and len(path) > 1 and not _is_field_path(stage, path):
            if path[0] != stage:
                continue
            path = path[1:]
        elif not primary:
            continue
        _merge(data, path, value)
    return data


def _is_field_path(stage: str, path: list[str]) -> bool:
    """``grasp.select.x`` on the grasp stage is its field ``grasp`` (a stage name and a field name at
    once), not the stage prefix: the prefix is stripped only where what follows is a field."""
    names = set(field_names(stage_class(stage)))
    return path[0] == stage and path[0] in names and path[1] not in names


# ---------------------------------------------------------------- validation (pydantic)
def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


@functools.cache
def _model_for(cls):
    """A pydantic model with the dataclass's fields, types and defaults; unknown fields forbidden."""
    from pydantic import ConfigDict, create_model

    hints = _hints(cls)
    fields = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        # every field optional here: one left out keeps the default it has where it sits (a nested
        # config's default may differ from its class's); one given is validated against its type
        fields[f.name] = (_model_for(tp) if dataclasses.is_dataclass(tp) else tp, None)
    return create_model(f"{cls.__name__}Fields", __config__=ConfigDict(extra="forbid"), **fields)


def _build(cls, model, given: Mapping, base=None):
    """``base`` (the default instance at this place) with the given fields replaced."""
    base = cls() if base is None else base
    kwargs = {}
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init or f.name not in given:
            continue
        value = getattr(model, f.name)
        if dataclasses.is_dataclass(hints[f.name]):
            sub = given[f.name] if isinstance(given[f.name], Mapping) else {}
            value = _build(hints[f.name], value, sub, getattr(base, f.name))
        kwargs[f.name] = value
    return dataclasses.replace(base, **kwargs) if kwargs else base


def field_names(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.init]


def _locate(cls, loc: tuple) -> tuple[str, type | None]:
    """The dotted field name of a pydantic error location and the dataclass holding it."""
    names, owner = [], cls
    for part in loc:
        if not isinstance(part, str):
            names.append(f"[{part}]")
            continue
        names.append(part)
        hints = _hints(owner) if owner is not None and dataclasses.is_dataclass(owner) else {}
        nxt = hints.get(part)
        if len(names) < len(loc):
            owner = nxt if dataclasses.is_dataclass(nxt) else None
    return ".".join(names).replace(".[", "["), owner


def make_config(cls, overrides: Mapping | None = None, stage: str | None = None):
    """``cls`` with ``overrides`` (nested dicts) applied, validated; every error is one UserError line."""
    from pydantic import ValidationError

    where = f"{stage}." if stage else ""
    overrides = dict(overrides or {})
    try:
        model = _model_for(cls).model_validate(overrides)
    except ValidationError as exc:
        err = exc.errors()[0]
        name, owner = _locate(cls, tuple(err["loc"]))
        if err["type"] == "extra_forbidden":
            valid = ", ".join(field_names(owner)) if owner is not None else ""
            raise UserError(f"unknown config field {where}{name}; valid fields here: {valid}") from None
        raise UserError(f"config field {where}{name}: {err['msg']} (got {err.get('input')!r})") from None
    try:
        return _build(cls, model, overrides)
    except (ValueError, TypeError) as exc:
        raise UserError(f"config {stage or cls.__name__}: {exc}") from None


def load_stage(stage: str, config_file: str | Path | None = None, sets: Iterable[str] = (),
               file_data: Mapping | None = None, primary: bool = True):
    """The config of ``stage`` from a file and ``--set`` overrides (either may be absent)."""
    if file_data is None and config_file:
        file_data = read_config_file(config_file)
    return make_config(stage_class(stage), overrides_for(stage, sets, file_data, primary), stage)


def check_sets(sets: Iterable[str], stages: Iterable[str]) -> None:
    """A ``--set`` that names a stage this command does not use is an error, not silently ignored."""
    stages = list(stages)
    for item in sets:
        path, _ = parse_set(item)
        if path[0] in STAGES and len(path) > 1 and path[0] not in stages:
            raise UserError(f"--set {item}: this command does not use stage [{path[0]}] "
                            f"(its stages: {', '.join(stages)})")


# ---------------------------------------------------------------- command-line arguments
def add_config_args(parser, stages: list[str]) -> None:
    """``--config FILE`` and repeated ``--set FIELD=VALUE`` for a command that uses ``stages``."""
    first = stages[0]
    parser.add_argument("--config", metavar="FILE",
                        help=f"TOML or YAML file of stage tables; this command reads [{'], ['.join(stages)}] "
                        "(`robo-abc config defaults` lists every field)")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="FIELD=VALUE",
                        help=f"override one config field, after --config (repeatable): a field of [{first}] "
                        f"(e.g. {_example(first)}) or STAGE.FIELD=VALUE")
    parser.set_defaults(config_stages=list(stages))


def _example(stage: str) -> str:
    return {"build": "clear_frame.window_after=8", "query": "top_k=3", "grasp": "use_part=false",
            "eval": "main_k=3", "serve": "max_k=20", "flows": "workers=4"}.get(stage, "FIELD=VALUE")


def from_args(args, stage: str):
    """The config of ``stage`` from a command's ``--config`` and ``--set`` (see :func:`add_config_args`)."""
    stages = getattr(args, "config_stages", [stage])
    sets = getattr(args, "sets", None) or []
    check_sets(sets, stages)
    cfile = getattr(args, "config", None)
    cache = getattr(args, "_config_file_data", None)
    if cfile and cache is None:
        cache = read_config_file(cfile)
        args._config_file_data = cache
    return load_stage(stage, sets=sets, file_data=cache, primary=stage == stages[0])


def given_fields(args, stage: str) -> set[str]:
    """The top-level fields of ``stage`` that ``--config`` or ``--set`` gave (not left at their default)."""
    stages = getattr(args, "config_stages", [stage])
    cfile = getattr(args, "config", None)
    data = getattr(args, "_config_file_data", None) or (read_config_file(cfile) if cfile else None)
    return set(overrides_for(stage, getattr(args, "sets", None) or [], data, primary=stage == stages[0]))


def to_dict(config) -> dict:
    """A config as plain JSON-able data (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def to_toml(tables: Mapping[str, Mapping]) -> str:
    """Stage tables as a TOML file that :func:`read_config_file` reads back (``None`` fields are
    left out, as comments: TOML has no null, and a missing field takes its default)."""

    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v, ensure_ascii=False)
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"cannot write {v!r} as TOML")

    out: list[str] = []

    def table(name: str, data: Mapping) -> None:
        scalars = {k: v for k, v in data.items() if not isinstance(v, Mapping)}
        out.append(f"[{name}]")
        for k, v in scalars.items():
            out.append(f"# {k} = (none)" if v is None else f"{k} = {value(v)}")
        out.append("")
        for k, v in data.items():
            if isinstance(v, Mapping):
                table(f"{name}.{k}", v)

    for stage, data in tables.items():
        table(stage, data)
    return "\n".join(out)


# ---------------------------------------------------------------- documenting defaults
def describe(cls, prefix: str = "", defaults=None, method: bool = False) -> list[dict]:
    """Every field of ``cls`` (nested ones dotted) with its default and where that default comes from.

    ``source`` is "paper", "not the paper's", "paper: not given" or "project": a config class
    says which defaults are the paper's (``PAPER``: field -> what the paper says, in ``paper``)
    and which are not (``DIFFERS``: field -> the paper's rule); any other field of a method stage
    is one the paper leaves open, of any other stage the project's choice. ``note`` is the
    field's own comment in the source.
    """
    comments = _field_comments(cls)
    hints = _hints(cls)
    defaults = cls() if defaults is None else defaults
    paper, differs = getattr(cls, "PAPER", {}), getattr(cls, "DIFFERS", {})
    out = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            out.extend(describe(tp, f"{prefix}{f.name}.", getattr(defaults, f.name), method))
            continue
        if f.name in paper:
            source, says = "paper", paper[f.name]
        elif f.name in differs:
            source, says = "not the paper's", differs[f.name]
        else:
            source, says = ("paper: not given" if method else "project"), ""
        out.append({"field": prefix + f.name, "type": _type_name(tp), "default": _jsonable(getattr(defaults, f.name)),
                    "source": source, "paper": says, "note": comments.get(f.name, ""), "class": cls.__name__})
    return out


def paper_config(config):
    """``config`` (a config dataclass, nested ones included) with every default that is not the paper's
    (``DIFFERS``) set to the paper's value (``PAPER_VALUE``): the rule the benchmarks' ``@paper`` rows
    measure the defaults against, in the same run."""
    cls = type(config)
    hints = _hints(cls)
    values = getattr(cls, "PAPER_VALUE", {})
    missing = set(getattr(cls, "DIFFERS", {})) - set(values)
    if missing:
        raise ValueError(f"{cls.__name__}: no PAPER_VALUE for {sorted(missing)}")
    changes = {}
    for f in dataclasses.fields(config):
        if not f.init:
            continue
        if dataclasses.is_dataclass(hints[f.name]):
            changes[f.name] = paper_config(getattr(config, f.name))
        elif f.name in values:
            changes[f.name] = values[f.name]
    return dataclasses.replace(config, **changes)


def describe_stage(stage: str) -> list[dict]:
    return describe(stage_class(stage), method=stage in METHOD_STAGES)


def _jsonable(v):
    return json.loads(json.dumps(v, default=str))


def _type_name(tp) -> str:
    return getattr(tp, "__name__", None) if isinstance(tp, type) else str(tp).replace("typing.", "")


@functools.cache
def _field_comments(cls) -> dict[str, str]:
    """``{field: comment}`` from the ``#`` comments above or beside each field of a dataclass's source."""
    import inspect
    import re

    try:
        lines = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        return {}
    out, pending = {}, []
    for line in lines[1:]:
        s = line.strip()
        if s.startswith("#"):
            pending.append(s.lstrip("# ").strip())
            continue
        m = re.match(r"([A-Za-z_][A-Za-z0-9_]*)\s*:\s*[^=]+(=.*)?$", s)
        if m and not s.startswith(("def ", "class ", "return")):
            beside = s.split("  # ", 1)[1].strip() if "  # " in s else ""
            text = " ".join(pending + ([beside] if beside else []))
            if text:
                out[m.group(1)] = text
            pending = []
        else:
            pending = []
            if s.startswith("def "):
                break
    return out
