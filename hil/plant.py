"""The plant core: the "real" vehicle, stepped one lockstep frame at a time. No sockets.

Truth = the published model (:mod:`hil.dynamics`) + the scenario's hidden effects
(:mod:`hil.effects`) + faults (:mod:`hil.faults`), flown through the actuators
(:mod:`hil.actuators`) and observed by the sensors (:mod:`hil.sensors`).

Contract (the same as Gymnasium's reset/step, with time owned here):

* ``frame = plant.sense()`` — the sensor frame at the current simulation time ``t_us``;
* ``plant.step(command)`` — apply the answer to that frame (or None: hold the last command,
  a missing answer) and integrate one frame period; ``t_us`` advances by ``frame_period_us``.

Integration: RK4 at ``frame_period / substeps`` (default 4 ms / 2 = 2 ms, argued in
:mod:`hil.integrator`) on the augmented state y = [x (9), Φ, δe (actuator positions),
north position]. The elevator delay (hidden effect) is realised on that grid.

Three forms of the same frame (``Plant(..., fast=..., compiled=...)``):

* the clear form (``fast=False``): :func:`hil.integrator.rk4_step` over numpy arrays with
  :func:`hil.dynamics.derivative`, :func:`hil.actuators.actuator_rates` and the sensors fed a
  :class:`hil.sensors.SensorTruth`: the reference;
* the float form (``compiled=False``): the same RK4 over a tuple of 12 Python floats with
  :func:`hil.dynamics.derivative_scalar` (the vehicle's constants and the hidden effects'
  coefficients taken once per fault change, :class:`hil.dynamics.ScalarModel`), and the
  sensors fed floats (:meth:`hil.sensors.SensorModels.sample_values`; ``hfv sim`` takes
  them as floats, :meth:`Plant.sense_readings`, without the frame objects);
* the compiled form (default): the float form's RK4 frame in one numba kernel
  (:func:`_frame_compiled` with :func:`hil.dynamics.derivative_compiled`, cached on disk),
  the sensors as in the float form.

Same IEEE operations in the same order, so the three fly bit for bit the same flight
(tests/test_plant.py flies them side by side, with faults and hidden effects). A 4 ms frame's
integration (``step``) costs 550 µs in the clear form, 50 µs in the float form and 15 µs
compiled (medians at load average 5.8 on 2 cores, tools/bench_plant.py --forms-only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from hil import actuators, dynamics, effects, trim
from hil.faults import FaultState, UnsupportedFault
from hil.integrator import rk4_step
from hil.measurements import ActuatorCommand, ActuatorSaturation, SensorFrame, TruthSample
from hil.parameters import VehicleParameters, nominal
from hil.scenario import Scenario
from hil.sensors import SensorModels, SensorReadings, SensorTruth
from hil.state import N_STATES, S, U

#: Lockstep frame period, µs (250 Hz: the IMU rate).
DEFAULT_FRAME_PERIOD_US = 4000
#: Integration sub-steps per frame (2 ms step).
DEFAULT_SUBSTEPS = 2

_PHI, _DE, _NORTH = N_STATES, N_STATES + 1, N_STATES + 2
_V, _ALPHA, _THETA = int(S.V), int(S.ALPHA), int(S.THETA)  # plain ints: fast indices
_N_AUGMENTED = N_STATES + 3  # x (9), Φ, δe, north position


#: The vehicle is lost (:func:`loss_of_vehicle`) when its state leaves this envelope; the flight
#: ends there. The published model (Parker et al. 2007, DESIGN §2) is a cruise model: its
#: aerodynamics and scramjet thrust are curve fits around Mach 8, 85 000 ft and α of a few
#: degrees, and its validity range is not published. The bounds are therefore wide, where no
#: controlled flight goes (the paper's flights stay within 0-6° of α and ±1000 ft, ±100 ft/s
#: of the start) and the model has plainly stopped describing a vehicle:
#: altitude below sea level (the atmosphere's and the trim envelope's floor, ft);
LOSS_MIN_ALTITUDE_FT = 0.0
#: speed below 1000 ft/s (Mach ≈ 1: no scramjet, no hypersonic aerodynamics; the scenario's
#: trim envelope starts there, hil.scenario.ENVELOPE_SPEEDS_FPS), or above 20 000 ft/s (its
#: top);
LOSS_SPEED_RANGE_FPS = (1_000.0, 20_000.0)
#: |α| above 90°: flying sideways or backwards, with the polynomial fits in α (made for a few
#: degrees; the twin's evaluation envelope is 0-6°, hil.evaluation.ENVELOPE_ALPHA) long past
#: meaning anything, rad. Not lower: the dt-mpsp flight of the elevator_delay scenario
#: without the delay in its twin (README, "declared") departs to α = 64° at 13.5 s and
#: recovers in this model (V down to 6606 ft/s); a tighter bound would end that flight, a
#: decision about the model's validity the project has not taken.
LOSS_MAX_ALPHA_RAD = math.radians(90.0)


def loss_of_vehicle(state) -> str | None:
    """Why the vehicle with ``state`` (S order, ft, ft/s, rad) is lost, or None while it is
    inside the envelope above. A non-finite state (the integration diverged) is lost too."""
    if type(state) is np.ndarray and state.dtype == np.float64 and state.ndim == 1:
        values = state[:N_STATES].tolist()  # (= float() of each: the plant's per-frame call)
        h, v, alpha = values[S.H], values[S.V], values[S.ALPHA]
        total = sum(values)  # finite iff every value is (or an overflow: then the long way)
        if (total - total == 0.0 and h >= LOSS_MIN_ALTITUDE_FT
                and LOSS_SPEED_RANGE_FPS[0] <= v <= LOSS_SPEED_RANGE_FPS[1]
                and abs(alpha) <= LOSS_MAX_ALPHA_RAD):
            return None
    values = [float(v) for v in state[:N_STATES]]
    bad = [S(i).name for i, v in enumerate(values) if not math.isfinite(v)]
    if bad:
        return f"non-finite state ({', '.join(bad)})"
    h, v, alpha = values[S.H], values[S.V], values[S.ALPHA]
    # short reasons: with "lost at t=…s: " they fit one 50-byte STATUSTEXT
    if h < LOSS_MIN_ALTITUDE_FT:
        return f"altitude {h:.0f} ft < {LOSS_MIN_ALTITUDE_FT:.0f} ft"
    low, high = LOSS_SPEED_RANGE_FPS
    if v < low:
        return f"speed {v:.0f} ft/s < {low:.0f} ft/s"
    if v > high:
        return f"speed {v:.0f} ft/s > {high:.0f} ft/s"
    if abs(alpha) > LOSS_MAX_ALPHA_RAD:
        limit_deg = math.degrees(LOSS_MAX_ALPHA_RAD)
        return f"alpha {math.degrees(alpha):.1f} deg beyond {limit_deg:.0f} deg"
    return None


class PlantError(RuntimeError):
    """The plant cannot start (for example, the scenario's initial condition has no trim)."""


@dataclass(frozen=True)
class PlantCounters:
    frames: int = 0
    held_commands: int = 0  # frames stepped with no new command (missing answer)


class Plant:
    """One vehicle flying one scenario. Deterministic given the scenario (seed included)."""

    def __init__(self, scenario: Scenario, vehicle: VehicleParameters | None = None,
                 frame_period_us: int = DEFAULT_FRAME_PERIOD_US,
                 substeps: int = DEFAULT_SUBSTEPS, apply_scheduled_faults: bool = True,
                 fast: bool = True, compiled: bool = True):
        """``fast`` selects the float form of the frame (default) or the clear numpy form;
        ``compiled`` (with ``fast``) integrates the frame in the numba kernel rather than in
        Python floats. All three fly the same (see the module docstring)."""
        if frame_period_us <= 0 or substeps <= 0:
            raise PlantError("frame period and sub-steps must be positive")
        self.scenario = scenario
        self.published = vehicle if vehicle is not None else nominal()
        self.effects = scenario.hidden_effects
        self.actuator_params = scenario.actuators
        self.frame_period_us = frame_period_us
        self.substeps = substeps
        self.dt = frame_period_us * 1e-6 / substeps
        self.faults = FaultState()
        self.fast = fast
        self.compiled = bool(fast and compiled)
        if self.compiled:
            _load_kernels()
        self._increments = effects.increments(self.effects, self.published.geometry)
        self._increment_coefficients = effects.increment_coefficients(self.effects)
        self._in_force_key: tuple | None = None  # (published, aero factor) of the cache below
        self._extra = np.array([getattr(self.effects, n) for n in effects.HiddenEffects.names()])
        start = scenario.initial
        result = trim.trim(start.altitude_ft, start.speed_fps, self.published,
                           increments=self._increments)
        if not result.success:
            raise PlantError(f"no trim at the initial condition: {result.message}")
        self.initial_trim = result
        self._y = np.concatenate([result.state, result.inputs, [0.0]])
        self.command = result.inputs.copy()  # held until the flight computer answers
        self._limited = self._limit(self.command)
        self.t_us = 0
        self.frame_index = 0
        self._frames = self._held_commands = 0
        self._frame_constants_key: FaultState | None = None  # the faults of the array below
        delay_steps = int(round(self.effects.elevator_delay_s / self.dt))
        self._elevator_history = _DelayLine(float(result.inputs[U.ELEVATOR]), delay_steps + 1)
        self.rng = np.random.default_rng(scenario.seed)
        self.sensors = SensorModels(scenario.sensors, self.published.atmosphere, self.rng)
        self._pending = sorted(self._schedule(scenario), key=lambda e: e[0]) \
            if apply_scheduled_faults else []
        self.fault_log: list[tuple[int, str, str, float]] = []
        #: Why the vehicle was lost (:func:`loss_of_vehicle`), from the frame it happened on;
        #: None while it flies. A lost vehicle's flight is :attr:`finished`.
        self.lost: str | None = None
        self._apply_due_faults()

    @property
    def counters(self) -> PlantCounters:
        return PlantCounters(frames=self._frames, held_commands=self._held_commands)

    def _limit(self, command: np.ndarray) -> tuple[float, float, int]:
        """(Φ_c', δe_c', saturation bits) of ``command`` after the position limits."""
        phi_cmd, de_cmd = command.tolist()
        return actuators.limited_commands_scalar(phi_cmd, de_cmd, self.actuator_params)

    # ------------------------------------------------------------------ truth model
    @property
    def vehicle(self) -> VehicleParameters:
        """The true vehicle in force (published model with the airframe damage applied).

        Built once per airframe fault change, not on every access."""
        self._update_in_force()
        return self._vehicle

    def _update_in_force(self) -> None:
        """Refresh the vehicle in force and what is derived from it (its scalar model and
        coefficient array) when the published model or the airframe damage changed."""
        factor = self.faults.aero_factor
        key = self._in_force_key
        if key is not None and key[0] is self.published and key[1] == factor:
            return
        vehicle = (self.published if factor == 1.0
                   else self.published.with_aero(self.published.aero.scaled(factor)))
        self._vehicle = vehicle
        self._model = dynamics.scalar_model(vehicle, self._increment_coefficients)
        self._model_array = dynamics.scalar_model_array(self._model)
        self._aero = vehicle.aero.as_array()
        self._aero.flags.writeable = False  # shared by every TruthSample until the next fault
        self._in_force_key = (self.published, factor)

    @property
    def state(self) -> np.ndarray:
        """True vehicle state (9,), a copy."""
        return self._y[:N_STATES].copy()

    def true_value(self, index: int) -> float:
        """One element of the true state (``index`` of :class:`hil.state.S`), a float: what
        an evaluation reading one value every frame needs, without building a
        :class:`TruthSample`."""
        return float(self._y[index])

    @property
    def actuator_positions(self) -> np.ndarray:
        """(Φ, δe) at the actuators, a copy."""
        return self._y[_PHI:_DE + 1].copy()

    def _aero_elevator(self, servo_position: float) -> float:
        """δe as the aerodynamics sees it: delayed (hidden effect) and scaled (LOE fault)."""
        if len(self._elevator_history) > 1:
            servo_position = self._elevator_history.oldest
        return self.faults.elevator_effectiveness * servo_position

    def _rhs(self, limited_command: np.ndarray, vehicle: VehicleParameters):
        stuck = self.faults.elevator_stuck
        params = self.actuator_params

        def f(t, y):
            x = y[:N_STATES]
            u_aero = np.array([y[_PHI], self._aero_elevator(y[_DE])])
            ydot = np.empty_like(y)
            ydot[:N_STATES] = dynamics.derivative(t, x, u_aero, vehicle, self._increments)
            ydot[_PHI:_DE + 1] = actuators.actuator_rates(y[_PHI:_DE + 1], limited_command,
                                                          params, stuck)
            # downrange: ẋ_N = V cos γ
            ydot[_NORTH] = x[S.V] * np.cos(x[S.THETA] - x[S.ALPHA])
            return ydot

        return f

    # ------------------------------------------------------------------ faults
    @staticmethod
    def _schedule(scenario: Scenario):
        for fault in scenario.faults:
            yield (round(fault.time_s * 1e6), fault.unit, fault.type, fault.severity)
            if fault.clear_time_s is not None:
                yield (round(fault.clear_time_s * 1e6), fault.unit, "ok", 0.0)

    def inject(self, unit: str, type_: str, severity: float = 0.0) -> None:
        """Apply a fault now (raises :class:`hil.faults.UnsupportedFault`)."""
        if type_ == "delayed" and severity > self.scenario.sensors.max_delay_s:
            raise UnsupportedFault(f"{unit}/delayed: {severity:g} s is beyond the sensors' "
                                   f"max_delay_s = {self.scenario.sensors.max_delay_s:g} s")
        self.faults = self.faults.apply(unit, type_, severity)
        self.fault_log.append((self.t_us, unit, type_, severity))

    def schedule(self, t_us: int, unit: str, type_: str, severity: float = 0.0) -> None:
        """Apply a fault at simulation time ``t_us`` (at the first frame at or after it).
        Validated now: raises :class:`hil.faults.UnsupportedFault` like :meth:`inject`."""
        self.faults.apply(unit, type_, severity)  # validate only
        self._pending.append((t_us, unit, type_, severity))
        self._pending.sort(key=lambda e: e[0])
        self._apply_due_faults()

    def _apply_due_faults(self) -> None:
        while self._pending and self._pending[0][0] <= self.t_us:
            _, unit, type_, severity = self._pending.pop(0)
            self.inject(unit, type_, severity)

    # ------------------------------------------------------------------ contract
    def sense(self) -> SensorFrame:
        """The sensor frame at the current time (streams that are due)."""
        if self.fast:
            return self._sense_fast()
        limited, bits = actuators.limited_commands(self.command, self.actuator_params)
        positions = self._y[_PHI:_DE + 1]
        if actuators.rate_saturated(positions, limited, self.actuator_params):
            bits |= ActuatorSaturation.ELEVATOR_RATE
        x = self._y[:N_STATES]
        u_aero = np.array([positions[U.PHI], self._aero_elevator(positions[U.ELEVATOR])])
        force = dynamics.specific_force_body(x, u_aero, self.vehicle, self._increments)
        truth = SensorTruth(t_us=self.t_us, frame_index=self.frame_index, state=x.copy(),
                            specific_force_b=force, north_position=float(self._y[_NORTH]),
                            phi=float(positions[U.PHI]), elevator=float(positions[U.ELEVATOR]),
                            phi_command=float(limited[U.PHI]),
                            elevator_command=float(limited[U.ELEVATOR]), saturation=bits)
        return self.sensors.sample(truth, self.faults.sensors)

    def step(self, command: ActuatorCommand | None) -> None:
        """Apply ``command`` (None holds the last one) and integrate one frame."""
        if command is None:
            self._held_commands += 1
        else:
            self.command = np.array([command.phi, command.elevator], dtype=float)
            self._limited = self._limit(self.command)
        if self.fast:
            self._step_fast()
        else:
            limited, _ = actuators.limited_commands(self.command, self.actuator_params)
            f = self._rhs(limited, self.vehicle)
            t = self.t_us * 1e-6
            for _ in range(self.substeps):
                self._y = rk4_step(f, t, self._y, self.dt)
                t += self.dt
                self._elevator_history.append(self._y[_DE])
        self.t_us += self.frame_period_us
        self.frame_index += 1
        self._frames += 1
        if self.lost is None:
            self.lost = loss_of_vehicle(self._y)
        self._apply_due_faults()

    def truth(self) -> TruthSample:
        """True state, the inputs the aerodynamics sees and the coefficients in force.

        ``state`` and ``inputs`` are new arrays; ``aero`` and ``extra`` are read-only arrays
        shared until the next airframe fault."""
        self._update_in_force()
        y = self._y
        inputs = np.array([y[_PHI], self._aero_elevator(y[_DE])])
        return TruthSample(t_us=self.t_us, state=y[:N_STATES].copy(), inputs=inputs,
                           aero=self._aero, extra=self._extra)

    # ------------------------------------------------------------------ fast form
    def _sense_fast(self) -> SensorFrame:
        """:meth:`sense` over floats (same values as the clear form)."""
        return self.sensors.sample_values(*self._sensor_truth_values())

    def sense_readings(self) -> SensorReadings:
        """:meth:`sense` as :class:`hil.sensors.SensorReadings` (plain floats, no frame
        objects; ``readings_frame(plant.sense_readings())`` equals ``plant.sense()``, bit for
        bit, tests/test_plant.py): the per-frame call of the in-process flight, whose link
        reads the floats directly. The truth of the float form, whatever ``fast``."""
        return self.sensors.sample_readings(*self._sensor_truth_values())

    def _sensor_truth_values(self) -> tuple:
        """The arguments of :meth:`hil.sensors.SensorModels.sample_values` (the fields of a
        :class:`hil.sensors.SensorTruth` as floats, and the sensor faults)."""
        params = self.actuator_params
        phi_c, de_c, bits = self._limited
        y = self._y.tolist()
        phi, de = y[_PHI], y[_DE]
        # rate saturation: |(δe_c' − δe)/τ_e| > rate_max (actuators.rate_saturated)
        if abs((de_c - de) / params.elevator_time_constant_s) > params.elevator_rate_limit:
            bits |= ActuatorSaturation.ELEVATOR_RATE
        self._update_in_force()
        force = dynamics.specific_force_scalar(y, phi, self._aero_elevator(de), self._model)
        return (self.t_us, self.frame_index, y, force, y[_NORTH], phi, de, phi_c, de_c, bits,
                self.faults.sensors)

    def _step_fast(self) -> None:
        """Integrate one frame: :func:`hil.integrator.rk4_step` of :meth:`_rhs`, over a
        tuple of 12 floats (same operations in the same order as the clear form)."""
        phi_c, de_c, _ = self._limited
        self._update_in_force()
        history = self._elevator_history
        if self.compiled:
            if self._frame_constants_key is not self.faults:
                self._frame_constants = self._constants_of_the_frame()
            # (in place: every reader of _y copies it or reads it at once)
            history.head = _frame_compiled(
                self._y, self._model_array, self._frame_constants, phi_c, de_c,
                self.substeps, history.values, history.head, self._y)
            return
        params = self.actuator_params
        effectiveness = self.faults.elevator_effectiveness
        stuck = self.faults.elevator_stuck
        tau_phi, tau_e = params.phi_time_constant_s, params.elevator_time_constant_s
        rate_max = params.elevator_rate_limit
        model = self._model
        low = -rate_max
        delayed = len(history) > 1
        derivative = dynamics.derivative_scalar
        cos = math.cos
        de_line = history.oldest  # the delayed δe of this sub-step (changes at each append)

        def f(y):
            # δe as the aerodynamics sees it: delayed (hidden effect), scaled (LOE fault)
            de_aero = effectiveness * (de_line if delayed else y[_DE])
            xdot = derivative(y, y[_PHI], de_aero, model)
            # dΦ/dt = (Φ_c' − Φ)/τ_Φ;  dδe/dt = clip((δe_c' − δe)/τ_e, ±rate_max), 0 if stuck
            dphi = (phi_c - y[_PHI]) / tau_phi
            if stuck:
                dde = 0.0
            else:
                dde = (de_c - y[_DE]) / tau_e
                # actuators.clip(dde, −rate_max, rate_max), written out (8 calls a frame)
                dde = low if low > dde else dde
                dde = rate_max if rate_max < dde else dde
            # downrange: ẋ_N = V cos γ
            return xdot + (dphi, dde, y[_V] * cos(y[_THETA] - y[_ALPHA]))

        dt = self.dt
        half, sixth = 0.5 * dt, dt / 6.0
        y = tuple(self._y.tolist())
        for _ in range(self.substeps):
            # classical RK4, as hil.integrator.rk4_step
            k1 = f(y)
            k2 = f(_axpy(y, half, k1))
            k3 = f(_axpy(y, half, k2))
            k4 = f(_axpy(y, dt, k3))
            y = _rk4_sum(y, sixth, k1, k2, k3, k4)
            history.append(y[_DE])
            de_line = history.oldest
        self._y = np.array(y)

    def _constants_of_the_frame(self) -> np.ndarray:
        """[δe effectiveness, stuck (1/0), τ_Φ s, τ_e s, δe rate limit rad/s, step s]: what
        the compiled frame reads besides the model, rebuilt when the faults change."""
        params, faults = self.actuator_params, self.faults
        self._frame_constants_key = faults
        constants = np.array([faults.elevator_effectiveness, float(bool(faults.elevator_stuck)),
                              params.phi_time_constant_s, params.elevator_time_constant_s,
                              params.elevator_rate_limit, self.dt], dtype=float)
        constants.flags.writeable = False
        return constants

    @property
    def finished(self) -> bool:
        """The scenario's duration is flown, or the vehicle is lost (:attr:`lost`)."""
        return self.lost is not None or self.t_us >= round(self.scenario.duration_s * 1e6)


class _DelayLine:
    """The servo's elevator positions on the integration grid, oldest first: a full ring
    buffer of ``length`` values (what a ``deque(maxlen=length)`` held before; the compiled
    frame advances it in place). ``oldest`` is what the aerodynamics sees under the hidden
    elevator delay of ``length − 1`` sub-steps."""

    __slots__ = ("values", "head")

    def __init__(self, value: float, length: int) -> None:
        self.values = np.full(length, float(value))
        self.head = 0  # index of the oldest value

    def __len__(self) -> int:
        return len(self.values)

    @property
    def oldest(self) -> float:
        return float(self.values[self.head])

    def append(self, value: float) -> None:
        """Drop the oldest value, add ``value`` as the newest."""
        self.values[self.head] = value
        self.head = (self.head + 1) % len(self.values)


# The RK4 stage arithmetic of the fast form on the 12 floats of the augmented state, written
# out element by element: in CPython that is three times faster than a comprehension over
# zip(), and it is the same arithmetic as hil.integrator.rk4_step's array expressions.


def _axpy(y, h, k):
    """y + h·k for 12-tuples (an RK4 stage state)."""
    y0, y1, y2, y3, y4, y5, y6, y7, y8, y9, y10, y11 = y
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11 = k
    return (y0 + h * k0, y1 + h * k1, y2 + h * k2, y3 + h * k3, y4 + h * k4, y5 + h * k5,
            y6 + h * k6, y7 + h * k7, y8 + h * k8, y9 + h * k9, y10 + h * k10, y11 + h * k11)


def _rk4_sum(y, sixth, k1, k2, k3, k4):
    """y + (dt/6)·(k1 + 2 k2 + 2 k3 + k4) for 12-tuples (the RK4 update)."""
    y0, y1, y2, y3, y4, y5, y6, y7, y8, y9, y10, y11 = y
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11 = k1
    b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11 = k2
    c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11 = k3
    d0, d1, d2, d3, d4, d5, d6, d7, d8, d9, d10, d11 = k4
    return (y0 + sixth * (a0 + 2.0 * b0 + 2.0 * c0 + d0),
            y1 + sixth * (a1 + 2.0 * b1 + 2.0 * c1 + d1),
            y2 + sixth * (a2 + 2.0 * b2 + 2.0 * c2 + d2),
            y3 + sixth * (a3 + 2.0 * b3 + 2.0 * c3 + d3),
            y4 + sixth * (a4 + 2.0 * b4 + 2.0 * c4 + d4),
            y5 + sixth * (a5 + 2.0 * b5 + 2.0 * c5 + d5),
            y6 + sixth * (a6 + 2.0 * b6 + 2.0 * c6 + d6),
            y7 + sixth * (a7 + 2.0 * b7 + 2.0 * c7 + d7),
            y8 + sixth * (a8 + 2.0 * b8 + 2.0 * c8 + d8),
            y9 + sixth * (a9 + 2.0 * b9 + 2.0 * c9 + d9),
            y10 + sixth * (a10 + 2.0 * b10 + 2.0 * c10 + d10),
            y11 + sixth * (a11 + 2.0 * b11 + 2.0 * c11 + d11))


# The compiled form of one frame (numba, cached on disk): :meth:`Plant._step_fast`'s RK4 over
# the 12 floats of the augmented state, with :func:`hil.dynamics.derivative_compiled`, the
# actuator rates and the downrange rate, the same operations in the same order (so the same
# floats: tests/test_plant.py flies it beside the float and the clear forms). The elevator
# delay line is a ring buffer (``delay``, oldest at ``head``) that the kernel advances as the
# float form appends to its deque.


@njit(cache=True)
def _augmented_rate(y, de_line, delayed, k, phi_c, de_c, effectiveness, stuck, tau_phi,
                    tau_e, rate_max, out):
    """ẏ of the augmented state into ``out`` (the float form's ``f``)."""
    # δe as the aerodynamics sees it: delayed (hidden effect), scaled (LOE fault)
    de_aero = effectiveness * (de_line if delayed else y[_DE])
    dynamics.derivative_compiled(y, y[_PHI], de_aero, k, out)
    # dΦ/dt = (Φ_c' − Φ)/τ_Φ;  dδe/dt = clip((δe_c' − δe)/τ_e, ±rate_max), 0 if stuck
    out[_PHI] = (phi_c - y[_PHI]) / tau_phi
    if stuck:
        dde = 0.0
    else:
        dde = (de_c - y[_DE]) / tau_e
        low = -rate_max
        dde = low if low > dde else dde  # NaN passes through, as in the float form
        dde = rate_max if rate_max < dde else dde
    out[_DE] = dde
    # downrange: ẋ_N = V cos γ
    out[_NORTH] = y[_V] * math.cos(y[_THETA] - y[_ALPHA])


@njit(cache=True)
def _frame_compiled(y, k, constants, phi_c, de_c, substeps, delay, head, out):
    """``substeps`` classical RK4 steps from ``y``, the new augmented state written to
    ``out`` (which may be ``y`` itself: the plant's frame, in place, so that no array is
    boxed for Python at each frame); returns the delay line's new head. ``delay`` is advanced
    in place; ``k`` is the model array (:func:`hil.dynamics.scalar_model_array`),
    ``constants`` those of :meth:`Plant._constants_of_the_frame`."""
    effectiveness, stuck, tau_phi, tau_e = constants[0], constants[1] != 0.0, constants[2], \
        constants[3]
    rate_max, dt = constants[4], constants[5]
    n = y.shape[0]
    half, sixth = 0.5 * dt, dt / 6.0
    delayed = delay.shape[0] > 1
    k1, k2, k3, k4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    stage = np.empty(n)
    for i in range(n):  # (a no-op when out is y)
        out[i] = y[i]
    y = out
    for _ in range(substeps):
        de_line = delay[head]
        _augmented_rate(y, de_line, delayed, k, phi_c, de_c, effectiveness, stuck, tau_phi,
                        tau_e, rate_max, k1)
        for i in range(n):
            stage[i] = y[i] + half * k1[i]
        _augmented_rate(stage, de_line, delayed, k, phi_c, de_c, effectiveness, stuck,
                        tau_phi, tau_e, rate_max, k2)
        for i in range(n):
            stage[i] = y[i] + half * k2[i]
        _augmented_rate(stage, de_line, delayed, k, phi_c, de_c, effectiveness, stuck,
                        tau_phi, tau_e, rate_max, k3)
        for i in range(n):
            stage[i] = y[i] + dt * k3[i]
        _augmented_rate(stage, de_line, delayed, k, phi_c, de_c, effectiveness, stuck,
                        tau_phi, tau_e, rate_max, k4)
        for i in range(n):
            y[i] = y[i] + sixth * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        delay[head] = y[_DE]  # the deque's append: the oldest value drops out
        head = (head + 1) % delay.shape[0]
    return head


_kernels_loaded = False


def _load_kernels() -> None:
    """Load the compiled frame (from numba's on-disk cache; compiled the first time on a
    machine, a few seconds) once a process, when the first compiled plant is built, rather
    than in its first frame (as onboard/estimator.py does for its kernels)."""
    global _kernels_loaded
    if _kernels_loaded:
        return
    _kernels_loaded = True
    k = dynamics.scalar_model_array(dynamics.scalar_model(nominal()))
    y = np.zeros(_N_AUGMENTED)
    y[_V] = 1.0
    constants = np.array([1.0, 0.0, 1.0, 1.0, 1.0, 1e-3])
    constants.flags.writeable = False
    _frame_compiled(y, k, constants, 0.0, 0.0, 1, np.zeros(1), 0, y)
