"""Run configuration: one frozen dataclass tree, loaded from TOML and ``--set`` overrides.

Every process of a run (supervisor, robots, the reference simulator) reads the same resolved
``config.toml``, so the tree below is the single description of a scenario. Loading is strict:
an unknown key, a value of the wrong type or an impossible value raises :class:`ConfigError`
whose message names the dotted key, because a typo that silently falls back to a default would
make a sweep cell measure something other than what its row says.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w


class ConfigError(ValueError):
    """A bad configuration; the message is one line and names the key or file."""


@dataclass(frozen=True, slots=True)
class Gaussian:
    center: tuple[float, float]
    variance: float
    weight: float = 1.0


PAPER_GAUSSIANS = (Gaussian((0.2, 0.2), 0.2), Gaussian((0.8, 0.8), 0.2))


@dataclass(frozen=True, slots=True)
class SwarmConfig:
    n_robots: int = 10
    seed: int = 0
    # "random" (uniform in Q, seeded), "corner" (seeded, in [0, 0.25]^2) or explicit positions.
    initial: str | tuple[tuple[float, float], ...] = "random"


@dataclass(frozen=True, slots=True)
class ControlConfig:
    law: str = "mixing"  # "mixing" (H_alpha), "voronoi" (alpha = -inf), "potential" (eq. 10)
    alpha: float = -1.0  # -inf is allowed; law = "voronoi" forces it
    gain: float = 40.0  # the raw gradient is slow on the flat figure-5 density: M_i ~ 0.03
    rate_hz: float = 10.0
    # "gradient": u = -k dH/dp_i (the paper's controller, used for its figures);
    # "lloyd": u = k (C_i - p_i), the gradient divided by the cell mass M_i.
    step: str = "gradient"
    max_speed: float = 0.25  # units of Q per second
    prior_w: float | None = None  # prior w of the mixing function (finite footprints)


@dataclass(frozen=True, slots=True)
class EnvironmentConfig:
    density: str = "gaussians"  # "uniform", "gaussians", "grid"
    gaussians: tuple[Gaussian, ...] = PAPER_GAUSSIANS
    grid_file: str | None = None  # .npy array [iy, ix], row 0 at y = 0
    resolution: int = 100  # quadrature cells per side of Q


@dataclass(frozen=True, slots=True)
class NetworkConfig:
    topology: str = "disk"  # "disk" (range; no range = everyone), "knn", "graph", "full"
    range: float | None = None
    k: int = 3  # for topology = "knn"
    edges: tuple[tuple[int, int], ...] = ()  # undirected, for topology = "graph"
    loss: float = 0.0  # mean loss probability
    loss_model: str = "bernoulli"  # "bernoulli", "gilbert_elliott", "distance"
    burst_length: float = 4.0  # mean length of a loss burst, gilbert_elliott
    loss_scale: float = 0.5  # distance model: p(d) = 1 - (1 - loss) exp(-d / loss_scale)
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    jitter: str = "normal"  # "normal", "uniform", "exponential"
    reorder: bool = True  # False: each link delivers in send order
    staleness_s: float = 1.0  # a robot forgets a neighbour not heard from for this long
    poll_ms: float = 5.0  # a robot takes messages in this often between control ticks


@dataclass(frozen=True, slots=True)
class RunConfig:
    duration_s: float = 60.0
    tolerance: float = 2e-3  # converged: every robot slower than this (units/s) ...
    settle_s: float = 1.0  # ... on average over the last settle_s seconds
    metrics_hz: float = 10.0  # supervisor's sampling rate of H_alpha
    watchdog_s: float = 5.0  # a robot exits when its supervisor was silent this long
    startup_timeout_s: float = 60.0
    connect_timeout_s: float = 15.0  # a client waits this long for its router


FAILURE_MODES = ("crash", "stop", "freeze", "silent")


@dataclass(frozen=True, slots=True)
class Failure:
    at_s: float
    robots: tuple[int, ...]
    mode: str = "crash"


@dataclass(frozen=True, slots=True)
class Config:
    swarm: SwarmConfig = field(default_factory=SwarmConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    environment: EnvironmentConfig = field(default_factory=EnvironmentConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    run: RunConfig = field(default_factory=RunConfig)
    failures: tuple[Failure, ...] = ()

    @property
    def alpha(self) -> float:
        return -math.inf if self.control.law == "voronoi" else self.control.alpha


SECTIONS = {
    "swarm": SwarmConfig,
    "control": ControlConfig,
    "environment": EnvironmentConfig,
    "network": NetworkConfig,
    "run": RunConfig,
}


# ---- parsing -----------------------------------------------------------------------------


def _number(key: str, value: Any) -> float:
    if isinstance(value, str) and value.strip().lower() in ("-inf", "inf", "+inf"):
        return float(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{key}: expected a number, got {value!r}")
    if math.isnan(value):
        raise ConfigError(f"{key}: NaN is not allowed")
    return float(value)


def _integer(key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{key}: expected an integer, got {value!r}")
    return value


def _point(key: str, value: Any) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ConfigError(f"{key}: expected [x, y], got {value!r}")
    return (_number(key, value[0]), _number(key, value[1]))


def _table(key: str, value: Any, cls: type) -> Any:
    if not isinstance(value, dict):
        raise ConfigError(f"{key}: expected a table, got {value!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    for k in value:
        if k not in names:
            raise ConfigError(f"{key}.{k}: unknown key (known: {', '.join(sorted(names))})")
    return value


def _convert(key: str, value: Any, annotation: str) -> Any:
    """Convert a TOML value to the field type written in ``annotation`` (a string, PEP 563)."""
    optional = annotation.endswith(" | None")
    if optional:
        annotation = annotation.removesuffix(" | None")
    if annotation == "float":
        return _number(key, value)
    if annotation == "int":
        return _integer(key, value)
    if annotation == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if annotation == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    if annotation == "str | tuple[tuple[float, float], ...]":
        if isinstance(value, str):
            return value
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected \"random\", \"corner\" or a list of [x, y]")
        return tuple(_point(f"{key}[{i}]", v) for i, v in enumerate(value))
    if annotation == "tuple[Gaussian, ...]":
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list of {{center, variance, weight}} tables")
        out = []
        for i, g in enumerate(value):
            k = f"{key}[{i}]"
            _table(k, g, Gaussian)
            if "center" not in g or "variance" not in g:
                raise ConfigError(f"{k}: needs center and variance")
            out.append(
                Gaussian(
                    _point(f"{k}.center", g["center"]),
                    _number(f"{k}.variance", g["variance"]),
                    _number(f"{k}.weight", g.get("weight", 1.0)),
                )
            )
        return tuple(out)
    if annotation == "tuple[tuple[int, int], ...]":
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list of [i, j] pairs")
        out = []
        for i, e in enumerate(value):
            if not isinstance(e, (list, tuple)) or len(e) != 2:
                raise ConfigError(f"{key}[{i}]: expected [i, j], got {e!r}")
            out.append((_integer(f"{key}[{i}]", e[0]), _integer(f"{key}[{i}]", e[1])))
        return tuple(out)
    raise AssertionError(f"no converter for {annotation}")  # a programming error, not input


def _section(name: str, raw: Any, cls: type) -> Any:
    raw = _table(name, raw, cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in raw:
            kwargs[f.name] = _convert(f"{name}.{f.name}", raw[f.name], f.type)
    return cls(**kwargs)


def _failures(raw: Any) -> tuple[Failure, ...]:
    if not isinstance(raw, (list, tuple)):
        raise ConfigError("failures: expected a list of {at_s, robots, mode} tables")
    out = []
    for i, item in enumerate(raw):
        key = f"failures[{i}]"
        _table(key, item, Failure)
        if "at_s" not in item or "robots" not in item:
            raise ConfigError(f"{key}: needs at_s and robots")
        robots = item["robots"]
        if isinstance(robots, int) and not isinstance(robots, bool):
            robots = [robots]
        if not isinstance(robots, (list, tuple)) or not robots:
            raise ConfigError(f"{key}.robots: expected a non-empty list of robot ids")
        out.append(
            Failure(
                _number(f"{key}.at_s", item["at_s"]),
                tuple(_integer(f"{key}.robots", r) for r in robots),
                _convert(f"{key}.mode", item.get("mode", "crash"), "str"),
            )
        )
    return tuple(out)


def from_dict(raw: dict[str, Any]) -> Config:
    """Build and validate a :class:`Config` from a TOML-shaped dict."""
    for k in raw:
        if k not in SECTIONS and k != "failures":
            raise ConfigError(f"{k}: unknown section (known: {', '.join([*SECTIONS, 'failures'])})")
    parts = {name: _section(name, raw.get(name, {}), cls) for name, cls in SECTIONS.items()}
    cfg = Config(**parts, failures=_failures(raw.get("failures", [])))
    validate(cfg)
    return cfg


def _check(ok: bool, key: str, message: str) -> None:
    if not ok:
        raise ConfigError(f"{key}: {message}")


def validate(cfg: Config) -> None:
    """Reject values that cannot describe a run; each message names its key."""
    s, c, e, n, r = cfg.swarm, cfg.control, cfg.environment, cfg.network, cfg.run
    _check(s.n_robots >= 1, "swarm.n_robots", f"must be >= 1, got {s.n_robots}")
    _check(s.seed >= 0, "swarm.seed", f"must be >= 0, got {s.seed}")
    if isinstance(s.initial, str):
        _check(s.initial in ("random", "corner"), "swarm.initial",
               f"expected \"random\", \"corner\" or a list of [x, y], got {s.initial!r}")
    else:
        _check(len(s.initial) == s.n_robots, "swarm.initial",
               f"lists {len(s.initial)} positions but swarm.n_robots = {s.n_robots}")
        for i, (x, y) in enumerate(s.initial):
            _check(0 <= x <= 1 and 0 <= y <= 1, f"swarm.initial[{i}]",
                   f"({x}, {y}) lies outside the unit square")
            _check((x, y) not in s.initial[:i], f"swarm.initial[{i}]",
                   f"({x}, {y}) is taken by an earlier robot (coincident robots never part)")

    _check(c.law in ("mixing", "voronoi", "potential"), "control.law",
           f"expected \"mixing\", \"voronoi\" or \"potential\", got {c.law!r}")
    _check(abs(c.alpha) >= 0.05 and c.alpha != math.inf, "control.alpha",
           f"must be a number with |alpha| >= 0.05, or \"-inf\" (g_alpha degenerates as alpha "
           f"-> 0), got {c.alpha}")
    _check(c.gain > 0 and math.isfinite(c.gain), "control.gain", f"must be > 0, got {c.gain}")
    _check(0 < c.rate_hz <= 1000, "control.rate_hz", f"must be in (0, 1000], got {c.rate_hz}")
    _check(c.step in ("gradient", "lloyd"), "control.step",
           f"expected \"gradient\" or \"lloyd\", got {c.step!r}")
    _check(not (c.step == "lloyd" and c.law == "potential"), "control.step",
           "\"lloyd\" divides by a cell mass, which control.law = \"potential\" does not have")
    _check(c.max_speed > 0 and math.isfinite(c.max_speed), "control.max_speed",
           f"must be > 0, got {c.max_speed}")
    _check(c.prior_w is None or (c.prior_w > 0 and math.isfinite(c.prior_w)), "control.prior_w",
           f"must be > 0, got {c.prior_w}")
    _check(c.prior_w is None or (c.law == "mixing" and math.isfinite(c.alpha)), "control.prior_w",
           "is a term of the mixing function: only control.law = \"mixing\" with a finite alpha uses it")

    _check(e.density in ("uniform", "gaussians", "grid"), "environment.density",
           f"expected \"uniform\", \"gaussians\" or \"grid\", got {e.density!r}")
    if e.density == "gaussians":
        _check(len(e.gaussians) > 0, "environment.gaussians", "needs at least one Gaussian")
        from agent.density import density_from_config
        for i, g in enumerate(e.gaussians):
            _check(g.variance > 0 and math.isfinite(g.variance),
                   f"environment.gaussians[{i}].variance", f"must be > 0, got {g.variance}")
            _check(g.weight > 0 and math.isfinite(g.weight),
                   f"environment.gaussians[{i}].weight", f"must be > 0, got {g.weight}")
            _check(all(math.isfinite(v) for v in g.center),
                   f"environment.gaussians[{i}].center", "must be finite")
        try:
            density_from_config(e)
        except ValueError as exc:
            raise ConfigError(f"environment.gaussians: {exc}") from None
    if e.density == "grid":
        _check(e.grid_file is not None, "environment.grid_file",
               "is required when environment.density = \"grid\"")
        from agent.density import load_grid

        try:
            load_grid(e.grid_file)
        except ValueError as exc:
            raise ConfigError(f"environment.grid_file: {exc}") from None
    # a control step holds a few (neighbours + 1) x resolution^2 arrays: 500^2 is ~2 MB each
    _check(4 <= e.resolution <= 500, "environment.resolution",
           f"must be in [4, 500], got {e.resolution}")

    _check(n.topology in ("disk", "knn", "graph", "full"), "network.topology",
           f"expected \"disk\", \"knn\", \"graph\" or \"full\", got {n.topology!r}")
    _check(n.range is None or n.range > 0, "network.range", f"must be > 0, got {n.range}")
    _check(n.k >= 1, "network.k", f"must be >= 1, got {n.k}")
    for i, (a, b) in enumerate(n.edges):
        _check(0 <= a < s.n_robots and 0 <= b < s.n_robots and a != b, f"network.edges[{i}]",
               f"[{a}, {b}] is not a pair of distinct robot ids below {s.n_robots}")
    _check(0 <= n.loss <= 1, "network.loss", f"must be a probability in [0, 1], got {n.loss}")
    _check(n.loss_model in ("bernoulli", "gilbert_elliott", "distance"), "network.loss_model",
           f"expected \"bernoulli\", \"gilbert_elliott\" or \"distance\", got {n.loss_model!r}")
    _check(n.burst_length >= 1, "network.burst_length", f"must be >= 1, got {n.burst_length}")
    _check(not (n.loss_model == "gilbert_elliott" and n.loss >= 1), "network.loss",
           "must be < 1 for the gilbert_elliott model")
    _check(not (n.loss_model == "gilbert_elliott" and n.loss < 1
                and n.burst_length < n.loss / (1 - n.loss)), "network.burst_length",
           f"must be >= loss / (1 - loss) = {n.loss / (1 - min(n.loss, 0.999)):.3g} for a mean loss "
           f"of {n.loss} (the good state cannot leave faster than every step)")
    _check(n.loss_scale > 0, "network.loss_scale", f"must be > 0, got {n.loss_scale}")
    _check(0 <= n.latency_ms < 60_000, "network.latency_ms", f"must be in [0, 60000), got {n.latency_ms}")
    _check(0 <= n.jitter_ms < 60_000, "network.jitter_ms", f"must be in [0, 60000), got {n.jitter_ms}")
    _check(n.jitter in ("normal", "uniform", "exponential"), "network.jitter",
           f"expected \"normal\", \"uniform\" or \"exponential\", got {n.jitter!r}")
    _check(n.staleness_s > 0, "network.staleness_s", f"must be > 0, got {n.staleness_s}")
    _check(0.1 <= n.poll_ms <= 1000, "network.poll_ms", f"must be in [0.1, 1000], got {n.poll_ms}")

    _check(0 < r.duration_s < math.inf, "run.duration_s", f"must be > 0, got {r.duration_s}")
    _check(r.tolerance > 0, "run.tolerance", f"must be > 0, got {r.tolerance}")
    _check(r.settle_s > 0, "run.settle_s", f"must be > 0, got {r.settle_s}")
    _check(0 < r.metrics_hz <= 1000, "run.metrics_hz", f"must be in (0, 1000], got {r.metrics_hz}")
    _check(r.watchdog_s > 0, "run.watchdog_s", f"must be > 0, got {r.watchdog_s}")
    # the supervisor's heartbeat goes out once per metrics period: robots must hear several
    _check(r.watchdog_s >= 3 / r.metrics_hz, "run.watchdog_s",
           f"must be >= 3 / run.metrics_hz = {3 / r.metrics_hz:g} s, got {r.watchdog_s}")
    _check(r.startup_timeout_s > 0, "run.startup_timeout_s", f"must be > 0, got {r.startup_timeout_s}")
    _check(0 < r.connect_timeout_s <= 3600, "run.connect_timeout_s",
           f"must be in (0, 3600], got {r.connect_timeout_s}")

    for i, f in enumerate(cfg.failures):
        _check(0 <= f.at_s < r.duration_s, f"failures[{i}].at_s",
               f"must be in [0, run.duration_s = {r.duration_s:g}), got {f.at_s}")
        _check(f.mode in FAILURE_MODES, f"failures[{i}].mode",
               f"expected one of {', '.join(FAILURE_MODES)}, got {f.mode!r}")
        for rid in f.robots:
            _check(0 <= rid < s.n_robots, f"failures[{i}].robots",
                   f"robot {rid} does not exist (swarm.n_robots = {s.n_robots})")


# ---- overrides and files -----------------------------------------------------------------


def _parse_value(text: str) -> Any:
    """A ``--set`` value is TOML (``0.3``, ``"disk"``, ``[[0.1, 0.2]]``); bare words are strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``section.key=value`` strings to a TOML-shaped dict (returns a new dict)."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items()}
    for item in overrides:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        if key == "failures":
            out["failures"] = _parse_value(value)
            continue
        section, dot, name = key.partition(".")
        if not dot or section not in SECTIONS or not name:
            raise ConfigError(f"--set {key}: expected section.key with section one of {', '.join(SECTIONS)}")
        table = out.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{section}: expected a table")
        table[name] = _parse_value(value.strip())
    return out


def load(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Load a config file (None: the built-in defaults) and apply ``--set`` overrides."""
    raw: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            raw = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise ConfigError(f"{p}: config file not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    from_file = raw.get("environment", {}).get("grid_file") if isinstance(raw.get("environment"), dict) else None
    raw = apply_overrides(raw, overrides or [])
    env = raw.get("environment")
    if isinstance(env, dict) and isinstance(env.get("grid_file"), str):
        # relative to the config file if it came from there, else to the working directory;
        # absolute in the resolved config.toml that every process reads
        base = Path(path).parent if path is not None and env["grid_file"] == from_file else Path.cwd()
        env["grid_file"] = str((base / env["grid_file"]).resolve())
    return from_dict(raw)


def to_dict(cfg: Config) -> dict[str, Any]:
    """The TOML-shaped dict of a config; ``from_dict(to_dict(c)) == c``."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)
                    if getattr(v, f.name) is not None}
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
    tmp.write_text(dumps(cfg))
    os.replace(tmp, path)
