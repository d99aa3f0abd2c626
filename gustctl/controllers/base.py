"""The :class:`Controller` base class: what a gustctl controller (built-in or plugin) implements."""

from __future__ import annotations

import inspect
import math
import re
import time
from typing import Any, ClassVar, NamedTuple

import numpy as np

from ..errors import ClosedLoopDiverged
from ..hardware import Hardware
from ..sensors import Actuator, ActuatorLine, Sensors
from ..validation import check_bool, check_finite, check_integer

__all__ = ["Controller", "ControllerError", "ClosedLoopDiverged", "SENSOR_NAMES", "SettingInfo"]

#: The sensor channels, in the order of the measurement vector ``y``.
SENSOR_NAMES = ("cl", "theta", "theta_dot")


class ControllerError(RuntimeError):
    """A controller was misused (e.g. commanded before ``setup``) or returned a bad command."""


def _short(value: Any) -> str:
    """A value for a message: its repr, cut to 80 characters."""
    text = repr(value.item() if isinstance(value, np.generic) else value)
    return text if len(text) <= 80 else text[:77] + "..."


class SettingInfo(NamedTuple):
    """One row of :meth:`Controller.describe_settings`."""

    name: str          #: keyword of ``__init__``
    default: Any       #: default value (``None`` if there is none)
    unit: str          #: unit, ``""`` when dimensionless or not a number
    allowed: str       #: allowed values: a range (``">= 0"``) or a list of choices, ``""`` if unstated
    description: str   #: first sentence of its numpydoc entry


_KIND = {bool: "true, false", int: "number", float: "number", str: "text"}
_PARAM_LINE = re.compile(r"^(\w+)\s*:\s*(.*)$")
_BOUND = re.compile(r"(?:^|[\s,(])((?:>=|<=|>|<)\s*-?[\d.]+(?:e-?\d+)?)")


def _numpydoc_parameters(doc: str) -> dict[str, tuple[str, str]]:
    """``{name: (type spec, description)}`` from the ``Parameters`` section of a numpydoc string."""
    lines = inspect.cleandoc(doc or "").splitlines()
    out: dict[str, tuple[str, str]] = {}
    try:
        start = next(i for i, ln in enumerate(lines[:-1])
                     if ln.strip() == "Parameters" and set(lines[i + 1].strip()) == {"-"}) + 2
    except StopIteration:
        return out
    name = None
    for ln in lines[start:]:
        if ln and not ln[0].isspace():
            if ln.strip() and set(ln.strip()) == {"-"}:        # underline of the next section
                break
            m = _PARAM_LINE.match(ln.strip())
            if m is None:
                break
            name = m.group(1)
            out[name] = (m.group(2).strip(), "")
        elif name is not None and ln.strip():
            spec, text = out[name]
            out[name] = (spec, f"{text} {ln.strip()}".strip())
    return out


class Controller:
    """Base class of gustctl controllers (the pitch-acceleration command of a gust encounter).

    A controller is built from keyword *settings* (its tuning), is *set up* for a case (the plant
    and the time grid: this is where an optimal-control problem is solved or a gain computed),
    is *reset* before each run, and then maps sensor measurements to the pitch acceleration
    ``u = theta_ddot`` [rad/s^2] that the actuator holds until the next sample.
    :func:`gustctl.closedloop.simulate_closed_loop` drives it; the public methods below do the
    bookkeeping (checks, shapes, state) and call the underscore hooks a subclass provides.

    A subclass (built-in or plugin, see :mod:`gustctl.controllers.registry`) implements:

    1. Class attributes ``name`` (the registry name, lower case, no spaces or ``:,=``) and
       ``description`` (one line, shown by ``gustctl controllers``).
    2. ``__init__(self, *, setting=default, ...)``: keyword-only settings, each stored unchanged
       (after validation) as an attribute of the same name, and nothing else, as in
       scikit-learn estimators. :meth:`get_settings` reads them back through the signature, so
       ``type(c)(**c.get_settings())`` is an identical, not-yet-set-up controller. Settings
       are numbers, strings, booleans or ``None`` (they are written to JSON and parsed from
       ``name:key=value,...`` specs). Document each in the numpydoc ``Parameters`` section
       with its unit in brackets and its range (``gain : float`` / ``K [rad/s^2], >= 0``):
       :meth:`describe_settings` reads them from there for ``gustctl controllers --settings``.
    3. ``_setup(self, plant, grid, sensors)``: the design step, run once per case. ``plant`` is
       a :class:`gustctl.plant.Plant` (the *design model*: a run may integrate another "truth"
       plant), ``grid`` the :class:`gustctl.simulation.TimeGrid` of the run, ``sensors`` the
       :class:`gustctl.sensors.Sensors` (noise levels, and the sample rate:
       ``sensors.sample_period`` [s], ``None`` in continuous mode). The actuator
       (:class:`gustctl.sensors.Actuator`: ``u_max`` [rad/s^2], ``delay_samples``, ``u_rate_max``
       [rad/s^3], ``actuator_tau`` [s]) is stored as ``self.actuator_`` before ``_setup`` is
       called; a design that models the plant should model the actuator with it. A feedback design may
       use the model (``plant.params``, ``plant.linearize()``, the added-mass gain
       ``plant.params.added_mass_gain``) and the sensor specification, but **not** the gust:
       only the ``optimal`` planner reads ``plant.gust`` (and ``mpc``, through its probe). Store results in attributes ending
       in ``_`` (``gain_``, ``estimator_``). Optional; default does nothing.
    4. ``_reset(self, n_runs)``: clear the run state (estimates, last command) for ``n_runs``
       simultaneous runs (batch simulations stack independent runs along axis 0). Optional.
    5. ``_command(self, t, y)``: the control law, called at each sample instant ``t`` [s] with
       the measurements ``y``, an array of shape ``(n_runs, 3)`` whose columns are ``C_L`` [-],
       ``theta`` [rad], ``theta_dot`` [rad/s] (:data:`SENSOR_NAMES`), possibly noisy. ``C_L`` is
       measured while the previous command is still held, so it contains its added-mass term
       ``D a``, with ``a = self.a_applied_`` (shape ``(n_runs,)``): the pitch acceleration the
       actuator applies at the sample instant, the command it applied over the last sample
       period (``self.u_applied_``: delayed, rate-limited and saturated as ``self.actuator_``
       says) seen through its lag (equal to it without one). Both are read from the run's
       :class:`~gustctl.sensors.ActuatorLine`, ``self.actuator_line_``, the one object that
       applies the commands (also :meth:`~gustctl.sensors.ActuatorLine.in_flight`, the commands
       not yet applied). Return the new commands, shape ``(n_runs,)`` [rad/s^2], real and finite
       (:meth:`command` refuses anything else with a ``ControllerError``); the actuator
       delays, rate-limits and saturates them, the law need not. The law never sees the true state, the time of gust
       entry or the gust itself.
    6. Optionally, a continuous (every Runge-Kutta stage, noise-free) mode: set
       ``supports_continuous = True`` and implement ``_command_continuous(self, t, cl_free,
       theta, theta_dot) -> float`` (Python floats, one run). Here ``cl_free`` is the lift
       *without* the added-mass term of the command being computed, ``C_L = cl_free + D u``;
       the law closes that algebraic loop itself (``D`` is known from setup). Optionally also
       ``closed_loop_rate(self) -> float``, an estimate of the fastest closed-loop eigenvalue
       magnitude [1/s] the law creates, so the simulator can sub-step RK4. The simulator
       saturates the continuous command at ``u_max`` and uses this mode only when asked for by
       name (``Sensors(sample_rate="continuous")``).
    7. Optionally, an open-loop plan: set ``open_loop = True`` and implement ``_plan(self)``
       returning the held command per step of the setup grid, shape ``(N,)``. The simulator
       then plays it with a zero-order hold on that same grid and feeds no measurements.
    8. Optionally, work off the sample path: override :meth:`prepare` (and, to have its
       deadline counted, :attr:`prepare_budget_s`). The sampled loop calls it right after each
       command has been computed and applied, before the plant is integrated over the sample,
       and times it apart from the command (``timing["prepare_median_s"]`` ...).

    The declared exceptions to "measurements only" set ``uses_gust_foreknowledge = True``: the
    ``optimal`` controller, a planner with perfect foreknowledge of the gust (as in the paper), the
    yardstick the feedback laws are compared with, not a feedback law; and ``mpc``, which reads
    the gust only as an upstream probe measures it (:class:`gustctl.preview.GustProbe`: the air
    up to ``preview`` chords ahead of the leading edge, each reading from its sample on).
    """

    #: Registry name.
    name: ClassVar[str] = ""
    #: One-line description.
    description: ClassVar[str] = ""
    #: Whether :meth:`command_continuous` is available (law at every RK4 stage, no noise).
    supports_continuous: ClassVar[bool] = False
    #: Whether the controller plays a precomputed plan (see :meth:`plan`).
    open_loop: ClassVar[bool] = False
    #: Whether the design reads the true gust (only the ``optimal`` planner does).
    uses_gust_foreknowledge: ClassVar[bool] = False

    @classmethod
    def reads_sensors(cls) -> bool:
        """Whether the commands depend on the measurements: not for an open-loop plan, nor for
        a law that commands nothing (``none``), so sensor settings would have no effect."""
        return not cls.open_loop

    # ---- settings ------------------------------------------------------------------
    @classmethod
    def setting_names(cls) -> tuple[str, ...]:
        """Names of the keyword settings accepted by ``__init__``."""
        sig = inspect.signature(cls.__init__)
        names = []
        for p in list(sig.parameters.values())[1:]:
            if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                raise TypeError(f"controller {cls.__name__}: __init__ must list its settings "
                                f"explicitly (no *args/**kwargs), found {p}")
            names.append(p.name)
        return tuple(names)

    @classmethod
    def default_settings(cls) -> dict[str, Any]:
        """The settings' defaults, from the signature of ``__init__``."""
        sig = inspect.signature(cls.__init__)
        return {p.name: (None if p.default is p.empty else p.default)
                for p in list(sig.parameters.values())[1:]}

    @classmethod
    def describe_settings(cls) -> list[SettingInfo]:
        """Each setting for users: name, default, unit, allowed values and a short description.

        The default comes from the signature of ``__init__``; unit (the first ``[...]``),
        allowed values (``{"a", "b"}`` in the type, or a bound such as ``>= 0`` in the text;
        otherwise the kind of the default: ``"number"``, ``"true, false"``, ``"text"``) and
        description from the class's numpydoc ``Parameters`` section. A subclass may override
        this for settings its docstring cannot describe this way.
        """
        docs = _numpydoc_parameters(cls.__doc__ or "")
        rows = []
        for name, default in cls.default_settings().items():
            spec, text = docs.get(name, ("", ""))
            unit = re.search(r"\[([^\]]*)\]", text)
            choices = re.search(r"\{([^}]*)\}", spec)
            if choices:
                allowed = ", ".join(c.strip().strip("\"'") for c in choices.group(1).split(","))
            else:
                allowed = " and ".join(re.sub(r"\s+", " ", m) for m in _BOUND.findall(text.split(". ")[0]))
            if not allowed:
                allowed = _KIND.get(type(default), "")
            first = re.split(r"(?<=\.)\s", text, maxsplit=1)[0] if text else ""
            rows.append(SettingInfo(name, default, unit.group(1) if unit else "", allowed, first))
        return rows

    @classmethod
    def check_setting_types(cls, settings: dict[str, Any]) -> dict[str, Any]:
        """Refuse values whose type cannot be the setting's (``gain=true``, ``gain=yes``).

        A setting whose default is a number must be given a number, one whose default is a
        boolean a boolean (or true/false, yes/no, on/off). Returns the settings, with booleans
        given as words converted; the controller's ``__init__`` checks ranges.
        """
        defaults = cls.default_settings()
        out = dict(settings)
        for key, value in settings.items():
            default = defaults.get(key)
            if isinstance(default, bool):
                out[key] = check_bool(key, value)
            elif isinstance(default, (int, float)) and value is not None:
                check_finite(key, value)
        return out

    def get_settings(self) -> dict[str, Any]:
        """The tuning, as given at construction: ``{name: value}``."""
        return {k: getattr(self, k) for k in self.setting_names()}

    def clone(self) -> "Controller":
        """A new, not-yet-set-up controller with the same settings."""
        return type(self)(**self.get_settings())

    def spec(self) -> str:
        """The ``name:key=value,...`` form of this controller (parsed by ``make_controller``)."""
        items = ",".join(f"{k}={v}" for k, v in self.get_settings().items())
        return f"{self.name}:{items}" if items else self.name

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_settings().items())
        return f"{type(self).__name__}({args})"

    # ---- lifecycle -----------------------------------------------------------------
    @property
    def is_setup(self) -> bool:
        """Whether :meth:`setup` has run."""
        return getattr(self, "_setup_done", False)

    def setup(self, plant, grid, sensors=None, actuator=None) -> "Controller":
        """Design the controller for a case; returns ``self``.

        The wall time of the design is kept as ``setup_wall_s_`` [s] (a run reports it as
        ``timing["setup_s"]``).

        Parameters
        ----------
        plant : gustctl.plant.Plant
            The design model.
        grid : gustctl.simulation.TimeGrid
            The grid of the run (the plan of an open-loop controller lives on it).
        sensors : gustctl.sensors.Sensors or gustctl.hardware.Hardware, optional
            Sensor specification; default ``Sensors()``: noise-free, sampled at
            :data:`gustctl.sensors.DEFAULT_SAMPLE_RATE`. A :class:`~gustctl.hardware.Hardware`
            gives the sensors and the actuator at once.
        actuator : gustctl.sensors.Actuator, optional
            Actuator (delay, rate limit, bound, lag); default ``Actuator()``: ideal. Stored as
            ``actuator_`` before ``_setup`` runs; ``hardware_`` holds both as one value.
        """
        if isinstance(sensors, Hardware):
            if actuator is not None:
                raise TypeError("setup: give a Hardware, or sensors and an actuator, not both")
            sensors, actuator = sensors.sensors(), sensors.actuator
        if sensors is None:
            sensors = Sensors()
        if actuator is None:
            actuator = Actuator()
        if not isinstance(actuator, Actuator):
            raise TypeError(f"actuator must be a gustctl.sensors.Actuator, got {type(actuator).__name__}")
        self.plant_ = plant
        self.grid_ = grid
        self.sensors_ = sensors
        self.actuator_ = actuator
        self.hardware_ = Hardware.from_parts(sensors, actuator)
        self.added_mass_gain_ = float(plant.params.added_mass_gain)
        start = time.perf_counter()
        self._setup(plant, grid, sensors)
        self.setup_wall_s_ = time.perf_counter() - start
        self._setup_done = True
        self.reset()
        return self

    def reset(self, n_runs: int = 1, seeds=None, line: ActuatorLine | None = None) -> None:
        """Clear the run state for ``n_runs`` simultaneous runs (integer >= 1).

        ``line`` is the run's :class:`~gustctl.sensors.ActuatorLine`, the one object that applies
        the commands (the closed loop passes its own); without one the controller makes a line
        of ``actuator_`` and pushes its commands through it itself (a controller driven by hand).

        ``seeds`` are the runs' noise seeds (a batch's, one per run); default the sensors'
        seed for every run. They are kept as ``run_seeds_`` for a law that draws noise of its
        own (the ``mpc`` controller's gust probe), so that run ``i`` of a batch equals the
        single run with its seed.
        """
        self.n_runs_ = check_integer("n_runs", n_runs, ge=1)
        if seeds is None:
            sensors = getattr(self, "sensors_", None)
            seeds = [0 if sensors is None else sensors.seed] * self.n_runs_
        seeds = [check_integer("seed", sd, ge=0) for sd in np.ravel(seeds)]
        if len(seeds) != self.n_runs_:
            raise ValueError(f"reset: {len(seeds)} seeds for {self.n_runs_} runs")
        self.run_seeds_ = tuple(seeds)
        if line is None:
            sensors = getattr(self, "sensors_", None)
            period = None if sensors is None else sensors.sample_period
            line = getattr(self, "actuator_", Actuator()).line(self.n_runs_, period)
            self._owns_line = True
        else:
            if not isinstance(line, ActuatorLine) or line.applied.shape != (self.n_runs_,):
                raise ValueError(f"reset: line must be an ActuatorLine for {self.n_runs_} runs")
            self._owns_line = False
        self.actuator_line_ = line
        self._reset(self.n_runs_)

    @property
    def u_applied_(self) -> np.ndarray:
        """The command the actuator applied over the last sample period [rad/s^2], per run
        (``actuator_line_.applied``: delayed, rate-limited, saturated)."""
        return self.actuator_line_.applied

    @property
    def a_applied_(self) -> np.ndarray:
        """The pitch acceleration the wing feels at the current sample instant [rad/s^2], per run
        (``actuator_line_.a``: the lag's output; ``u_applied_`` without a lag)."""
        return self.actuator_line_.a

    def command(self, t: float, y) -> np.ndarray:
        """The sampled control law: new held command(s) from the measurements.

        Parameters
        ----------
        t : float
            Sample time [s].
        y : array_like, shape (n_runs, 3) or (3,)
            Measured ``[C_L, theta, theta_dot]`` [-, rad, rad/s] per run.

        Returns
        -------
        ndarray, shape (n_runs,)
            Pitch acceleration the law commands [rad/s^2]. The actuator applies it delayed,
            rate-limited and saturated (``actuator_``, through ``actuator_line_``).

        Raises
        ------
        ControllerError
            When the law returns anything but ``n_runs`` real numbers, finite for every live run
            whose measurements are finite (a complex value, text, the wrong shape, NaN from finite
            measurements): the one check of a law's commands (:meth:`_checked_commands`), the same
            for ``gustctl simulate``, a study's tasks and a caller by hand, naming the controller,
            the sample and the value.
        """
        self._require_setup()
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"controller {self.name!r}: the sample time must be finite, got {t!r}")
        y = np.asarray(y, dtype=float)
        if y.ndim == 1:
            y = y[None, :]
        if y.shape != (self.n_runs_, 3):
            raise ValueError(f"controller {self.name!r}: measurements must have shape "
                             f"({self.n_runs_}, 3) [C_L, theta, theta_dot], got {y.shape}")
        u = self._checked_commands(self._command(t, y), t, (self.n_runs_,),
                                   np.isfinite(y).all(axis=1) & self.actuator_line_.live)
        if self._owns_line:
            self.actuator_line_.push(u)
            self.actuator_line_.advance()
        return u

    def command_continuous(self, t: float, cl_free: float, theta: float, theta_dot: float) -> float:
        """The continuous law (every RK4 stage, one run, no noise); see item 6 of the class notes."""
        if not self.supports_continuous:
            raise ControllerError(f"controller {self.name!r} has no continuous mode; "
                                  "give the sensors a sample rate")
        self._require_setup()
        finite = math.isfinite(cl_free) and math.isfinite(theta) and math.isfinite(theta_dot)
        return self._checked_commands(self._command_continuous(t, cl_free, theta, theta_dot), t, (), finite)

    def plan(self) -> np.ndarray:
        """The open-loop plan on the setup grid, shape ``(N,)`` [rad/s^2] (``open_loop`` only)."""
        if not self.open_loop:
            raise ControllerError(f"controller {self.name!r} is a feedback law, it has no plan")
        self._require_setup()
        n = self.grid_.n_steps
        return self._checked_commands(self._plan(), None, (n,), True, what="plan")

    def _checked_commands(self, raw: Any, t: float | None, shape: tuple, finite_in: Any, *,
                          what: str = "command") -> Any:
        """The law's output as commands [rad/s^2]: real numbers, of ``shape``, and finite wherever its
        inputs were (``finite_in``, per run; a run whose measurements are already non-finite has
        diverged, which the closed loop reports as such). The one check of every command a law
        returns, sampled (:meth:`command`), continuous (:meth:`command_continuous`) or planned
        (:meth:`plan`), whoever drives it (the closed loop of ``gustctl simulate``, a study's task,
        a caller by hand): a violation is a :class:`ControllerError` naming the controller, the
        sample (its index and time ``t`` [s]) and the bad value, never a value cast silently (a
        complex command's imaginary part dropped, a string parsed).

        Returns ``raw`` as a float array of ``shape`` (a float for ``shape == ()``), bitwise the
        values returned."""
        if not shape and type(raw) is float:                  # the continuous laws' own type: nothing to convert
            if math.isfinite(raw) or not finite_in:
                return raw
            raise ControllerError(f"controller {self.name!r} returned a non-finite command "
                                  f"{self._sample_text(t, None, what)}: {raw!r}")

        def refuse(why: str, value: Any, index: int | None = None) -> ControllerError:
            return ControllerError(f"controller {self.name!r} returned {why} {self._sample_text(t, index, what)}: "
                                   f"{_short(value)}")

        arr = raw if type(raw) is np.ndarray else None
        if arr is None or arr.dtype.kind not in "fiu":
            try:
                arr = np.asarray(raw)
                if arr.dtype.kind == "O":          # a list of Python numbers, or of anything else
                    arr = np.asarray(raw, dtype=float)
            except Exception:  # noqa: BLE001 - whatever the law returned, it is named, not raised through
                raise refuse("a value that is not real numbers", raw) from None
            if arr.dtype.kind == "c":
                flat = np.ravel(arr)
                bad = np.flatnonzero(flat.imag != 0)
                i = int(bad[0]) if bad.size else 0
                raise refuse("a complex command", flat[i] if flat.size else arr, i if shape else None)
            if arr.dtype.kind not in "fiu":
                raise refuse(f"a value of type {arr.dtype}, not real numbers", raw)
        u = np.asarray(arr, dtype=float)
        u = u.reshape(-1) if shape else (u.reshape(()) if u.size == 1 else u)
        if u.shape != shape:
            if what == "plan":
                raise ControllerError(f"controller {self.name!r}: plan must be {shape[0]} finite values, "
                                      f"got shape {np.shape(arr)}")
            raise ControllerError(f"controller {self.name!r} returned shape {u.shape}, expected {shape}")
        bad = ~np.isfinite(u) & finite_in
        if bad.any():
            i = int(np.flatnonzero(np.ravel(bad))[0])
            raise refuse("a non-finite command", np.ravel(u)[i], i if shape else None)
        return u if shape else float(u)

    def _sample_text(self, t: float | None, index: int | None, what: str) -> str:
        """``"at sample 3 (t = 0.015 s), run 1"``: where a bad command came from."""
        if what == "plan":
            return "in its plan" + ("" if index is None else f" at step {index}")
        parts = []
        sensors, grid = getattr(self, "sensors_", None), getattr(self, "grid_", None)
        period = None if sensors is None else sensors.sample_period
        if period is not None and grid is not None:
            parts.append(f"at sample {int(round((t - float(grid.t[0])) / period))} (t = {t:.6g} s)")
        else:
            parts.append(f"at t = {t:.6g} s")
        if index is not None and getattr(self, "n_runs_", 1) > 1:
            parts.append(f"run {index}")
        return ", ".join(parts)

    def prepare(self) -> None:
        """Work off the sample path; the default does nothing.

        Called by the sampled loop right after a command has been computed and applied, before
        the plant is integrated over the sample (so it may use the command just applied,
        ``u_applied_``, and get the next command ready: a warm start, a factorisation, a
        shifted plan). The loop calls it only when the controller's class overrides it, and
        times it apart from :meth:`command`: ``timing["prepare_median_s"]``,
        ``["prepare_p99_s"]``, ``["prepare_max_s"]`` [s], and
        ``["prepare_deadline_misses"]``, the preparations longer than
        :attr:`prepare_budget_s`.

        The command time (``timing["command_median_s"]`` ...) is the time on the sample path,
        between a measurement and its command. A law whose preparation would run on a second
        core, or be spread across samples, does its sample-path share in :meth:`command` and
        reports that as the command time; the time spent here is what that other core (or the
        idle time between samples) must absorb.
        """

    @property
    def prepare_budget_s(self) -> float | None:
        """Time allowed to one :meth:`prepare` call [s]; ``None`` (the default): no budget, and
        ``timing["prepare_deadline_misses"]`` is ``None``."""
        return None

    def closed_loop_rate(self) -> float | None:
        """Fastest closed-loop eigenvalue magnitude [1/s] of the continuous law, if known."""
        return None

    # ---- hooks ---------------------------------------------------------------------
    def _setup(self, plant, grid, sensors) -> None:
        pass

    def _reset(self, n_runs: int) -> None:
        pass

    def _command(self, t: float, y: np.ndarray) -> np.ndarray:
        raise NotImplementedError(f"controller {type(self).__name__} must implement _command(t, y)")

    def _command_continuous(self, t, cl_free, theta, theta_dot) -> float:
        raise NotImplementedError

    def _plan(self) -> np.ndarray:
        raise NotImplementedError

    def _require_setup(self) -> None:
        if not self.is_setup:
            raise ControllerError(f"controller {self.name!r} must be set up first: "
                                  "call setup(plant, grid, sensors)")
