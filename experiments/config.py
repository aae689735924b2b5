"""A scenario file: the sections of the lower layers composed into one frozen tree, loaded
from TOML and ``--set`` overrides.

Each section's dataclass and checks live beside the code that reads it
(``netmodel.settings``, ``agent.settings``, ``supervisor.settings``); this module only turns
TOML into those types, following the field annotations (``Literal`` names included), joins
them, applies overrides and writes the resolved ``config.toml`` that every process of a run
reads. Loading is strict: an unknown key, a value of the wrong type or an impossible value
raises :class:`ConfigError` whose one-line message names the dotted key, because a typo that
silently fell back to a default would make a sweep cell measure something other than what its
row says.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union

import tomli_w

from swarm_emulator.agent import control, dynamics, laws
from swarm_emulator.agent.settings import (ControlConfig, EnvironmentConfig, SafetyConfig, SensingConfig,
                                           SwarmConfig)
from swarm_emulator.netmodel.settings import NetworkConfig
from swarm_emulator.supervisor.records import WriteError
from swarm_emulator.supervisor.settings import Failure, RunConfig, validate_failures


class ConfigError(ValueError):
    """A bad configuration; the message is one line and names the key or file."""


@dataclass(frozen=True, slots=True)
class Config:
    """A scenario: every section, each owned by the layer that reads it."""

    swarm: SwarmConfig = field(default_factory=SwarmConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    environment: EnvironmentConfig = field(default_factory=EnvironmentConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    run: RunConfig = field(default_factory=RunConfig)
    sensing: SensingConfig = field(default_factory=SensingConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    failures: tuple[Failure, ...] = ()

    @property
    def alpha(self) -> float:
        return self.control.effective_alpha


# section name -> its dataclass, read off Config so the two cannot disagree
SECTIONS = {name: cls for name, cls in typing.get_type_hints(Config).items() if name != "failures"}


def validate(cfg: Config, check_law: bool = True) -> None:
    """Each section's own checks, then the ones that join sections; one line naming the key.
    ``check_law``: also build the law once, so a user's law that does not import or build
    fails here, before anything starts (a run's own processes, which build it themselves,
    read their checked config.toml without)."""
    try:
        cfg.swarm.validate()
        cfg.control.validate()
        cfg.environment.validate()
        cfg.network.validate(cfg.swarm.n_robots)
        cfg.run.validate()
        cfg.sensing.validate()
        cfg.safety.validate(cfg.swarm.radius)
        if cfg.swarm.radius > 0:  # room for every body at the start
            control.initial_positions(cfg.swarm.n_robots, cfg.swarm.seed, cfg.swarm.initial, cfg.swarm.radius,
                                      dynamics.look_ahead(cfg))
        validate_failures(cfg.failures, cfg.run, cfg.swarm.n_robots)
        if check_law:
            laws.make_law(cfg)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


# ---- parsing: TOML values to the field types the sections declare ---------------------------


def _show(value: Any, limit: int = 60) -> str:
    """A value for an error message: its repr, cut short (a line, not a page)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


INFINITE_OK = ("control.alpha",)  # the one key where an infinity means something (Voronoi)
INT_RANGE = (-(2**63), 2**63 - 1)  # TOML's integers; tomllib reads longer ones too


def _in_int_range(key: str, value: int) -> int:
    if not INT_RANGE[0] <= value <= INT_RANGE[1]:
        raise ConfigError(f"{key}: {_show(value)} is out of range")  # float() would overflow
    return value


def _number(key: str, value: Any) -> float:
    if isinstance(value, str) and value.strip().lower() in ("-inf", "inf", "+inf"):
        value = float(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{key}: expected a number, got {_show(value)}")
    if isinstance(value, int):
        _in_int_range(key, value)
    if math.isnan(value):
        raise ConfigError(f"{key}: NaN is not allowed")
    if math.isinf(value) and key not in INFINITE_OK:
        # an infinite watchdog would leave processes behind, an infinite period never ticks
        raise ConfigError(f"{key}: must be finite, got {value}")
    return float(value)


def _either(options: list[str]) -> str:
    return options[0] if len(options) == 1 else f"{', '.join(options[:-1])} or {options[-1]}"


def _describe(tp: Any) -> str:
    """What a value of type ``tp`` looks like in TOML, for error messages."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Literal:
        return _either([f'"{a}"' for a in args])
    if origin in (Union, types.UnionType):
        return _either([_describe(a) for a in args if a is not type(None)])
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_describe(args[0])}"
        return "[" + ", ".join(_describe(a) for a in args) + "]"
    if dataclasses.is_dataclass(tp):
        return "{" + ", ".join(f.name for f in dataclasses.fields(tp)) + "} tables"
    if origin is dict:
        return "a table"
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}[tp]


def _convert(key: str, value: Any, tp: Any) -> Any:
    """``value`` (from TOML) as type ``tp``, or a ConfigError naming ``key``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is float:
        return _number(key, value)
    if tp is int or tp is bool or tp is str:
        if type(value) is not tp:  # bool is not an int here, nor a float
            raise ConfigError(f"{key}: expected {_describe(tp)}, got {_show(value)}")
        return _in_int_range(key, value) if tp is int else value
    if origin is Literal:
        if not isinstance(value, str) or value not in args:
            raise ConfigError(f"{key}: expected {_describe(tp)}, got {_show(value)}")
        return value
    if origin in (Union, types.UnionType):  # X | None, or a name | a list
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:
            return _convert(key, value, options[0])
        for option in options:
            literal = typing.get_origin(option) is Literal
            if isinstance(value, str) == literal:
                return _convert(key, value, option)
        raise ConfigError(f"{key}: expected {_describe(tp)}, got {_show(value)}")
    if origin is tuple:
        repeated = len(args) == 2 and args[1] is Ellipsis
        if not isinstance(value, list) or (not repeated and len(value) != len(args)):
            raise ConfigError(f"{key}: expected {_describe(tp)}, got {_show(value)}")
        items = args[:1] * len(value) if repeated else args
        return tuple(_convert(f"{key}[{i}]", v, t) for i, (v, t) in enumerate(zip(value, items)))
    if dataclasses.is_dataclass(tp):
        return _table(key, value, tp)
    if origin is dict:  # a free table for user code ([control.params]), which checks it
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a table, got {_show(value)}")
        return dict(value)
    raise AssertionError(f"no converter for {tp}")  # a programming error, not input


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def key_text(name: str) -> str:
    """A key as TOML writes it: bare, or quoted with its control characters escaped, so an
    error naming a key of any spelling stays one readable line."""
    return name if _BARE_KEY.fullmatch(name) else json.dumps(name)


def _table(key: str, value: Any, cls: type) -> Any:
    """A TOML table as the dataclass ``cls``: unknown keys and missing required keys refused."""
    if not isinstance(value, dict):
        raise ConfigError(f"{key}: expected a table, got {_show(value)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in value:
        if k not in fields:
            raise ConfigError(f"{key}.{key_text(k)}: unknown key (known: {', '.join(fields)})")
    for name, f in fields.items():
        if name not in value and f.default is dataclasses.MISSING \
                and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{key}.{name}: is required")
    return cls(**{k: _convert(f"{key}.{k}", v, hints[k]) for k, v in value.items()})


def from_dict(raw: dict[str, Any], check_law: bool = True) -> Config:
    """Build and validate a :class:`Config` from a TOML-shaped dict."""
    for k in raw:
        if k not in SECTIONS and k != "failures":
            raise ConfigError(f"{key_text(k)}: unknown section (known: {', '.join([*SECTIONS, 'failures'])})")
    parts = {name: _table(name, raw.get(name, {}), cls) for name, cls in SECTIONS.items()}
    failures = raw.get("failures", [])
    if not isinstance(failures, list):
        raise ConfigError(f"failures: expected {_describe(tuple[Failure, ...])}, got {_show(failures)}")
    cfg = Config(**parts, failures=tuple(_table(f"failures[{i}]", f, Failure)
                                         for i, f in enumerate(failures)))
    validate(cfg, check_law)
    return cfg


# ---- overrides and files -----------------------------------------------------------------


def _parse_value(text: str) -> Any:
    """A ``--set`` value is TOML (``0.3``, ``"disk"``, ``[[0.1, 0.2]]``); bare words are strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``section.key=value`` strings to a TOML-shaped dict (returns a new dict)."""
    values = {}
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        values[key.strip()] = _parse_value(value.strip())
    return apply_values(raw, values, origin="--set ")


def apply_values(raw: dict[str, Any], values: dict[str, Any], origin: str = "") -> dict[str, Any]:
    """Set dotted keys (``"network.loss"``, or ``"failures"``) of a TOML-shaped dict to values
    already parsed (returns a new dict); ``origin`` prefixes the error for a malformed key."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items()}
    for key, value in values.items():
        if key == "failures":
            out["failures"] = value
            continue
        section, dot, name = key.partition(".")
        if not dot or section not in SECTIONS or not name:
            raise ConfigError(f"{origin}{json.dumps(key) if key != key.strip() or not key.isprintable() else key}: "
                              f"expected section.key with section one of "
                              f"{', '.join(SECTIONS)}, or failures")
        table = out.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{section}: expected a table")
        *inner, name = name.split(".")  # control.params.spacing: a key of a nested table
        for i, part in enumerate(inner):
            sub = table.get(part, {})
            if not isinstance(sub, dict):
                raise ConfigError(f"{section}.{'.'.join(inner[:i + 1])}: expected a table")
            table[part] = table = dict(sub)  # a copy: the caller's dict stays as it was
        table[name] = value
    return out


SCENARIOS = "swarm_emulator.experiments.configs"  # the shipped scenario files


def shipped(package: str) -> list[str]:
    """The names of the TOML files shipped in ``package`` (scenarios, studies)."""
    files = importlib.resources.files(package)
    return sorted(p.name.removesuffix(".toml") for p in files.iterdir() if p.name.endswith(".toml"))


def named_file(text: str | Path, package: str, what: str, relative_to: Path | None = None) -> Path:
    """``text`` as a path (relative to ``relative_to`` if given), or the name of a TOML file
    shipped in ``package``; ``what`` names the kind of file in the error."""
    path = Path(relative_to or ".") / text
    if path.exists() or str(text).endswith(".toml"):
        return path
    if str(text) in shipped(package):
        return Path(str(importlib.resources.files(package) / f"{text}.toml"))
    raise ConfigError(f"{text}: neither a {what} file nor a built-in {what} ({', '.join(shipped(package))})")


def builtin_scenarios() -> list[str]:
    return shipped(SCENARIOS)


def scenario_path(text: str | Path, relative_to: Path | None = None) -> Path:
    """A scenario file, or the name of a built-in scenario (``fig7_potential``)."""
    return named_file(text, SCENARIOS, "scenario", relative_to)


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML file as a dict; a missing or malformed file is one line naming it."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: {what} file not found") from None
    except OSError as exc:  # a directory, no permission
        raise ConfigError(f"{p}: cannot read the {what} file ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:  # TOML is UTF-8
        raise ConfigError(f"{p}: not valid TOML (not UTF-8 at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None


def load(path: str | Path | dict[str, Any] | None = None, overrides: list[str] | None = None,
         values: dict[str, Any] | None = None, check_law: bool = True) -> Config:
    """Load a config file (None: the built-in defaults; a dict: a TOML-shaped scenario, whose
    relative ``environment.grid_file`` is relative to the working directory), apply ``--set``
    overrides, then ``values`` (dotted keys to parsed values, as a sweep sets them);
    ``check_law``: as :func:`validate`."""
    if isinstance(path, dict):
        raw, path = path, None
    else:
        raw = {} if path is None else read_toml(path, "config")
    from_file = raw.get("environment", {}).get("grid_file") if isinstance(raw.get("environment"), dict) else None
    raw = apply_values(apply_overrides(raw, overrides or []), values or {})
    env = raw.get("environment")
    if isinstance(env, dict) and isinstance(env.get("grid_file"), str):
        # relative to the config file if it came from there, else to the working directory;
        # absolute in the resolved config.toml that every process reads
        base = Path(path).parent if path is not None and env["grid_file"] == from_file else Path.cwd()
        try:
            env["grid_file"] = str((base / env["grid_file"]).resolve())
        except (OSError, ValueError) as exc:  # a NUL in the name, a loop of links
            raise ConfigError(f"environment.grid_file: {_show(env['grid_file'])} is not a usable "
                              f"path ({exc})") from None
    return from_dict(raw, check_law)


def to_dict(cfg: Config) -> dict[str, Any]:
    """The TOML-shaped dict of a config; ``from_dict(to_dict(c)) == c``."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)
                    if getattr(v, f.name) not in (None, {})}
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, float) and math.isinf(v):
            return str(v)  # TOML has inf, but "-inf" is the documented spelling
        return v

    d = plain(cfg)
    if not d["failures"]:
        del d["failures"]
    return d


def dumps(cfg: Config) -> str:
    return tomli_w.dumps(to_dict(cfg))


def save(cfg: Config, path: str | Path) -> None:
    """Write atomically: another process may be reading the file (never a half-written one)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(dumps(cfg))
        os.replace(tmp, path)
    except OSError as exc:  # a full disk: one line naming the file, nothing half-written
        tmp.unlink(missing_ok=True)
        raise WriteError(f"{path}: cannot write ({exc.strerror or exc})") from None
