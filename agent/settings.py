"""The ``[swarm]``, ``[control]``, ``[environment]`` and ``[sensing]`` sections: the robots, their
law, phi, and what a robot measures of phi.

Allowed names are ``Literal`` types, which the scenario loader enforces; each ``validate``
checks what a type cannot say and raises ``ValueError`` whose one-line message starts with the
dotted key. :class:`RobotScenario` is what a robot process reads of a scenario, so this layer
needs nothing from the one that composes scenarios.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from swarm_emulator.agent.density import density_from_config
from swarm_emulator.agent.plugins import is_path
from swarm_emulator.netmodel.settings import NetworkConfig, require

LawName = Literal["mixing", "voronoi", "potential"]
StepName = Literal["gradient", "lloyd"]
DensityName = Literal["uniform", "gaussians", "grid"]
InitialName = Literal["random", "corner"]
DynamicsName = Literal["single_integrator", "unicycle"]
BUILTIN_LAWS = typing.get_args(LawName)  # control.law: one of these, or package.module:Name
# ... or one of the laws that the paper leaves as remarks, shipped as laws of the protocol
REMARK_LAWS = ("estimator", "adaptive")
BUILTIN_DENSITIES = typing.get_args(DensityName)  # environment.density: the same
# A free table handed to user code ([control.params], [environment.params]), which checks it
Params = dict[str, Any]


def _named(value: str, builtin: tuple[str, ...], key: str, what: str) -> None:
    names = ", ".join(f'"{b}"' for b in builtin)
    require(value in builtin or is_path(value), key,
            f'expected {names} or the path of a {what} ("package.module:Name"), got {value!r}')


@dataclass(frozen=True, slots=True)
class Gaussian:
    center: tuple[float, float]
    variance: float
    weight: float = 1.0


PAPER_GAUSSIANS = (Gaussian((0.2, 0.2), 0.2), Gaussian((0.8, 0.8), 0.2))
# Every robot's neighbour table is indexed by robot id, so the simulator holds n x n of them:
# about 1 GB at this many robots, where a step takes seconds (75 ms at 1000 on 2 cores:
# docs/benchmarks.md, row `sim-1000-full`)
MAX_ROBOTS = 5000


@dataclass(frozen=True, slots=True)
class SwarmConfig:
    n_robots: int = 10
    seed: int = 0
    # "random" (uniform in Q, seeded), "corner" (seeded, in [0, 0.25]^2) or explicit positions.
    initial: InitialName | tuple[tuple[float, float], ...] = "random"
    # each robot a disc of this radius, in units of Q (0: points, which never collide); the
    # supervisor counts the collisions from the truth (supervisor.contacts); bodies pass through
    radius: float = 0.0
    # "single_integrator": a point that moves at the velocity its law asks; "unicycle": a body
    # with a heading (seeded at the start), driven by a speed and a turn rate (agent.dynamics)
    dynamics: DynamicsName = "single_integrator"

    def validate(self) -> None:
        require(1 <= self.n_robots <= MAX_ROBOTS, "swarm.n_robots",
                f"must be in [1, {MAX_ROBOTS}], got {self.n_robots}")
        require(self.seed >= 0, "swarm.seed", f"must be >= 0, got {self.seed}")
        require(0 <= self.radius < 0.25 and math.isfinite(self.radius), "swarm.radius",
                f"must be in [0, 0.25) (a disc in the unit square), got {self.radius}")
        if isinstance(self.initial, str):
            return
        require(len(self.initial) == self.n_robots, "swarm.initial",
                f"lists {len(self.initial)} positions but swarm.n_robots = {self.n_robots}")
        for i, (x, y) in enumerate(self.initial):
            require(0 <= x <= 1 and 0 <= y <= 1, f"swarm.initial[{i}]",
                    f"({x}, {y}) lies outside the unit square")
            require((x, y) not in self.initial[:i], f"swarm.initial[{i}]",
                    f"({x}, {y}) is taken by an earlier robot (coincident robots never part)")


@dataclass(frozen=True, slots=True)
class ControlConfig:
    # "mixing": H_alpha; "voronoi": alpha = -inf; "potential": eq. (10); "estimator": Remark 3
    # (agent.estimator); "adaptive": Remark 4 (agent.adaptive); or a user's law
    # "package.module:Name" (agent.laws), built with the [control.params] table
    law: str = "mixing"
    alpha: float = -1.0  # -inf is allowed; law = "voronoi" forces it
    gain: float = 40.0  # the raw gradient is slow on the flat figure-5 density: M_i ~ 0.03
    rate_hz: float = 10.0
    # "gradient": u = -k dH/dp_i (the paper's controller, used for its figures);
    # "lloyd": u = k (C_i - p_i), the gradient divided by the cell mass M_i.
    step: StepName = "gradient"
    max_speed: float = 0.25  # units of Q per second
    # a unicycle's: its turn-rate limit (rad/s), and the look-ahead distance of the near-identity
    # map from the law's velocity to (v, omega) (agent.dynamics; units of Q)
    max_turn_rate: float = 2 * math.pi
    look_ahead: float = 0.05
    prior_w: float | None = None  # prior w of the mixing function (finite footprints)
    params: Params = field(default_factory=dict)

    @property
    def effective_alpha(self) -> float:
        """The alpha the law uses: -inf for "voronoi", ``alpha`` otherwise."""
        return -math.inf if self.law == "voronoi" else self.alpha

    def validate(self) -> None:
        _named(self.law, BUILTIN_LAWS + REMARK_LAWS, "control.law", "law class")
        require(abs(self.alpha) >= 0.05 and self.alpha != math.inf, "control.alpha",
                f"must be a number with |alpha| >= 0.05, or \"-inf\" (g_alpha degenerates as "
                f"alpha -> 0), got {self.alpha}")
        require(self.gain > 0 and math.isfinite(self.gain), "control.gain", f"must be > 0, got {self.gain}")
        require(0 < self.rate_hz <= 1000, "control.rate_hz", f"must be in (0, 1000], got {self.rate_hz}")
        require(not (self.step == "lloyd" and self.law == "potential"), "control.step",
                "\"lloyd\" divides by a cell mass, which control.law = \"potential\" does not have")
        require(self.max_speed > 0 and math.isfinite(self.max_speed), "control.max_speed",
                f"must be > 0, got {self.max_speed}")
        require(self.max_turn_rate > 0 and math.isfinite(self.max_turn_rate), "control.max_turn_rate",
                f"must be > 0 (rad/s), got {self.max_turn_rate}")
        require(0 < self.look_ahead <= 0.25 and math.isfinite(self.look_ahead), "control.look_ahead",
                f"must be in (0, 0.25], got {self.look_ahead}")
        if self.prior_w is not None:
            require(self.prior_w > 0 and math.isfinite(self.prior_w), "control.prior_w",
                    f"must be > 0, got {self.prior_w}")
            require(self.law in ("mixing", "estimator") and math.isfinite(self.alpha), "control.prior_w",
                    "is a term of the mixing function: only control.law = \"mixing\" (or "
                    "\"estimator\") with a finite alpha uses it")


@dataclass(frozen=True, slots=True)
class EnvironmentConfig:
    # "uniform", "gaussians", "grid", or a user's phi "package.module:name" called as
    # phi(q, params) on (m, 2) points, params the [environment.params] table
    density: str = "gaussians"
    gaussians: tuple[Gaussian, ...] = PAPER_GAUSSIANS
    grid_file: str | None = None  # .npy array [iy, ix], row 0 at y = 0
    resolution: int = 100  # quadrature cells per side of Q
    params: Params = field(default_factory=dict)

    def validate(self) -> None:
        _named(self.density, BUILTIN_DENSITIES, "environment.density", "density function")
        require(not self.params or self.density not in BUILTIN_DENSITIES, "environment.params",
                f"the built-in density {self.density!r} takes no params")
        if self.density == "gaussians":
            require(len(self.gaussians) > 0, "environment.gaussians", "needs at least one Gaussian")
            for i, g in enumerate(self.gaussians):
                key = f"environment.gaussians[{i}]"
                require(g.variance > 0 and math.isfinite(g.variance), f"{key}.variance",
                        f"must be > 0, got {g.variance}")
                require(g.weight > 0 and math.isfinite(g.weight), f"{key}.weight",
                        f"must be > 0, got {g.weight}")
                require(all(math.isfinite(v) for v in g.center), f"{key}.center", "must be finite")
        if self.density == "grid":
            require(self.grid_file is not None, "environment.grid_file",
                    "is required when environment.density = \"grid\"")
        try:
            density_from_config(self)  # no mass in Q, an unreadable grid file
        except ValueError as exc:
            if self.density not in BUILTIN_DENSITIES:
                raise  # the user density's error names its key already
            key = "environment.grid_file" if self.density == "grid" else "environment.gaussians"
            raise ValueError(f"{key}: {exc}") from None
        # a control step holds a few (neighbours + 1) x resolution^2 arrays: 500^2 is ~2 MB each
        require(4 <= self.resolution <= 500, "environment.resolution",
                f"must be in [4, 500], got {self.resolution}")


@dataclass(frozen=True, slots=True)
class SensingConfig:
    # a robot's measurement of phi at its position (View.measurement) has Gaussian noise of
    # this standard deviation, in units of phi (which has mean 1 over Q), drawn per robot
    # and tick from its own stream of the run's seed
    noise: float = 0.0

    def validate(self) -> None:
        require(self.noise >= 0 and math.isfinite(self.noise), "sensing.noise",
                f"must be >= 0 and finite, got {self.noise}")


SafetyName = Literal["none", "barrier"]


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    # "barrier": each robot filters its law's velocity to keep clear of the neighbours it heard
    # (agent.safety); "none": the law's velocity as it is
    filter: SafetyName = "none"
    gamma: float = 5.0  # the barrier's gain (1/s): dh/dt >= -gamma h
    distance: float | None = None  # the distance kept between centres; None: 2 swarm.radius
    # widen each neighbour's distance by how far it may have moved since its pose was sent
    age_aware: bool = False

    def validate(self, radius: float) -> None:
        require(self.gamma > 0 and math.isfinite(self.gamma), "safety.gamma", f"must be > 0, got {self.gamma}")
        if self.distance is not None:
            require(0 < self.distance < 1 and math.isfinite(self.distance), "safety.distance",
                    f"must be in (0, 1), got {self.distance}")
        require(self.filter == "none" or self.distance is not None or radius > 0, "safety.filter",
                '"barrier" keeps the robots a distance apart: set swarm.radius or safety.distance')

    def kept(self, radius: float) -> float:
        """The distance the barrier keeps between centres."""
        return 2 * radius if self.distance is None else self.distance


class RobotTimes(Protocol):
    """The ``[run]`` settings a robot process obeys (the section belongs to the supervisor)."""

    @property
    def watchdog_s(self) -> float: ...  # exit when the supervisor was silent this long
    @property
    def startup_timeout_s(self) -> float: ...  # ... or, before the start, this long
    @property
    def connect_timeout_s(self) -> float: ...  # wait this long for the router


class Deployment(Protocol):
    """The sections every process of a run reads: the robots, their law, phi."""

    @property
    def swarm(self) -> SwarmConfig: ...
    @property
    def control(self) -> ControlConfig: ...
    @property
    def environment(self) -> EnvironmentConfig: ...


class RobotScenario(Deployment, Protocol):
    """What a robot process reads of a scenario."""

    @property
    def network(self) -> NetworkConfig: ...
    @property
    def run(self) -> RobotTimes: ...
    @property
    def sensing(self) -> SensingConfig: ...
    @property
    def safety(self) -> SafetyConfig: ...
