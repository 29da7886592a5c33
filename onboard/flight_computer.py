"""The flight computer's core: sensor frame in, actuator command and telemetry out.

Numbers in, numbers out; no sockets, no clock (a ``clock`` callable may be injected by the
shell to time the MPSP solves). Each lockstep frame (4 ms) is two calls, in this order:

* :meth:`FlightComputer.answer` — the answer to the frame: the command already in force,
  computed from the frames before it. It costs nothing and depends on nothing in the frame
  but its time, so the shell sends it before anything else (docs/protocol.md §5, "Command
  latency"): no estimator, twin or MPSP work can delay a 250 Hz answer;
* :meth:`FlightComputer.update` — the frame's work, once the answer is out:

1. the Kalman filter (:mod:`onboard.estimator`) fuses the frame;
2. the forces and moment are rebuilt (:mod:`onboard.reconstruction`, paper §3.1) and the
   coefficient samples go to the digital twin (:mod:`onboard.twin`, §3.3), every frame;
3. every control period (20 ms) the twin is solved and, for ``dt-mpsp``, its coefficients
   become the MPSP prediction model (§4) when every channel is informative, or once the twin
   has detected a change (:data:`TWIN_AFTER_CHANGE_S`); the controller computes Φ and δe,
   held until the next update; an optional multisine excitation is added to δe (a setting,
   off by default), because identification from steady flight is weak (Remark 2). With an
   elevator delay τ in the twin's model (``ModelStructure.elevator_delay_s``, what
   ``hfv analyze`` finds), the twin is fed δe(t − τ) and the command is computed for the
   state predicted τ ahead through the servo positions already on their way;
4. when the estimate cannot be trusted (initialising, or a stale stream), the flight computer
   holds its last command and says so in its status bits (a logged fallback, never a crash).

A command computed in the update of frame *k* is therefore first flown in the answer to
frame *k* + 1: one frame (4 ms) after the estimate it was computed from, in lockstep and in
realtime alike, and in ``hfv sim`` (:meth:`FlightComputer.step` is ``answer`` then ``update``).
The controller plans from the estimate's time, as if its command applied at once; with
``FlightComputerConfig.compensate_latency`` (off by default, see there) it is handed the
actuator positions of now as committed over that frame, predicts the state 4 ms ahead and
computes the command for t + 4 ms (with an elevator delay τ in the twin's model, τ + 4 ms
ahead through the positions of [t − τ, t]; :meth:`FlightComputer._until_applied`).

It knows the published model and the mission only (DESIGN §1): never the plant's truth.
"""

from __future__ import annotations

import bisect
import collections
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hil import atmosphere
from hil.evaluation import DurationStatistics
from hil.measurements import ActuatorCommand, OnboardTelemetry, SensorFrame
from hil.mission import Mission
from hil.parameters import AeroCoefficients, VehicleParameters, nominal
from onboard.controllers import Committed, Controller, make_controller
from onboard.estimator import E, Estimate, EstimateFlag, Estimator, EstimatorConfig, _frozen
from onboard.reconstruction import (
    QDOT_HALF_WINDOW,
    QDOT_ORDER,
    CentredPitchAcceleration,
    reconstruct_scalar,
)
from onboard.twin import (
    CHANNELS,
    QBAR_UNIT_PSF,
    DigitalTwin,
    ModelIncrement,
    ModelStructure,
    TwinConfig,
)

#: Status bits of the flight computer (OnboardTelemetry.status, docs/protocol.md §7).
STATUS_HOLD = 1  # holding the last command: the estimate is not trusted
STATUS_MPSP_FAILED = 2  # the last MPSP solve failed; the controller's fallback flew
STATUS_TWIN_IN_USE = 4  # dt-mpsp: the prediction model is the twin's
STATUS_CHANGE = 8  # the twin detected a change (since start)
STATUS_EXCITING = 16  # the excitation multisine is on

#: Estimator flags that make the estimate unfit to fly on.
UNTRUSTED = (EstimateFlag.INITIALISING | EstimateFlag.STREAM_STALE_GYRO
             | EstimateFlag.STREAM_STALE_NAV)
_UNTRUSTED_BITS = int(UNTRUSTED)  # (an IntFlag & costs ~1 µs: the per-frame test on ints)

#: Frames by which ground/analysis/analyze.py delays α, δe, C_L, C_D to line up with the Kalman
#: filter's Q̇ (until it moves to the centred Q̇ the flight computer now uses).
TWIN_ALIGN_FRAMES = 3
#: Frames averaged into one twin sample (250 Hz → 50 Hz).
TWIN_AVERAGE_FRAMES = 5
#: Twin settings for the closed loop (measured at e856f27, before the one-frame command latency,
#: see the issue-3 note; re-measured in README.md since): the change detector is
#: held off for the first 3 s (the climb transient, elevator at its limit, gives large
#: model-independent errors) and after each alarm, and alarms at a CUSUM of 200. Memory
#: λ = 0.7 across the 1 s windows (TwinConfig's default is 0.5): the chain is cut at an alarm,
#: so λ only sets how much of the no-change past the estimate keeps. Measured on the paper's
#: flight (`hfv sim`, dt-mpsp, seeds 1–5, with the estimator's pitch re-acquisition): the
#: largest pre-fault envelope error over C_L/C_D/C_M was 2.21, 1.70, 2.25, 1.82, 2.01 % at
#: λ = 0.5 (the 2 % target missed on 3 of 5 seeds) and 0.98, 1.94, 1.59, 0.90, 1.77 % at
#: 0.7 (met on all five); 1.5 s after the fault C_D 1.98/6.91/1.21/4.17/3.70 % (0.5:
#: 1.97/7.27/1.20/4.42/3.81); altitude RMS after the fault 3–8 % higher (seed 1: 0.513 m
#: against 0.474 m). On seed 1, λ = 0.6 gave 1.18 % and 0.8 gave 0.89 % before the fault.
CLOSED_LOOP_TWIN = TwinConfig(holdoff_s=3.0, cusum_h=200.0, memory=0.7)

#: After the twin detects a change, the published model is known to be wrong: from this long
#: after the alarm (s) dt-mpsp flies on the twin's posterior mean (the data where they are
#: informative, the relaxed prior around the last estimate elsewhere) even while a channel is
#: not yet informative. Before any change it uses the twin only when every channel is
#: informative. Measured on the paper's flight (issue-3 note): 0.15 s.
TWIN_AFTER_CHANGE_S = 0.15

#: Extra twin signals the flight computer can supply (beyond α, δe).
SUPPLIED_SIGNALS = ("qhat", "mach", "qbar")

#: Frames of elevator history kept for a model with an elevator delay: the longest delay
#: (onboard.twin.MAX_ELEVATOR_DELAY_S = 0.2 s, 50 frames at 250 Hz) plus the centred
#: differentiator's lag, with margin.
ELEVATOR_HISTORY_FRAMES = 128


@dataclass(frozen=True)
class Excitation:
    """Multisine added to the elevator command: Σ a·sin(2π f t + φ). ``amplitude_deg`` per
    component; 0 switches it off. Frequencies chosen inside the short-period band (ASSUMED
    design choice): 0.25, 0.45, 0.75, 1.15 Hz with fixed phases, well below the first bending
    mode (ω1 = 21 rad/s, 3.3 Hz), so the excitation does not ring the structure."""

    amplitude_deg: float = 0.0
    frequencies_hz: tuple[float, ...] = (0.25, 0.45, 0.75, 1.15)
    phases_rad: tuple[float, ...] = (0.0, 1.7, 3.9, 5.1)

    def value(self, t: float) -> float:
        """δe increment at t, rad."""
        if self.amplitude_deg == 0.0:
            return 0.0
        a = math.radians(self.amplitude_deg)
        return a * sum(math.sin(2 * math.pi * f * t + p)
                       for f, p in zip(self.frequencies_hz, self.phases_rad, strict=True))


@dataclass(frozen=True)
class FlightComputerConfig:
    controller: str = "dt-mpsp"
    control_period_us: int = 20_000
    #: the plant's frame period, µs (docs/protocol.md §3): the command latency, since a
    #: command computed in a frame's update is first flown from the next frame on
    frame_period_us: int = 4_000
    #: plan for the state one frame ahead, predicted through the actuator positions of now
    #: (:meth:`FlightComputer._until_applied`); off by default: measured (issue 11) on the
    #: paper's flight it helps (dt-mpsp altitude RMS after the fault 0.494 m against 0.559 m
    #: without), but on the shipped hidden_effects scenario flown with the declared model
    #: it loses the vehicle after the fault (altitude RMS 11 km, 59 MPSP failures, against
    #: 0.72 m without)
    compensate_latency: bool = False
    excitation: Excitation = field(default_factory=Excitation)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    twin: TwinConfig = CLOSED_LOOP_TWIN
    structure: ModelStructure = field(default_factory=ModelStructure.published)
    #: the twin's centred Q̇ (:class:`onboard.reconstruction.CentredPitchAcceleration`)
    qdot_half_window: int = QDOT_HALF_WINDOW
    qdot_order: int = QDOT_ORDER


@dataclass
class FlightComputerCounters:
    frames: int = 0
    control_updates: int = 0
    holds: int = 0
    mpsp_failures: int = 0
    twin_samples: int = 0
    #: the controller's solve times, s (fixed memory: running statistics, issue 12 §5)
    solve_times_s: DurationStatistics = field(default_factory=DurationStatistics)


class FlightComputer:
    """One flight computer flying one mission with one controller."""

    def __init__(self, mission: Mission, config: FlightComputerConfig | None = None,
                 controller: Controller | None = None, vehicle: VehicleParameters | None = None,
                 clock: Callable[[], float] | None = None):
        self.mission = mission
        self.config = config if config is not None else FlightComputerConfig()
        self.published = vehicle if vehicle is not None else nominal()
        self._signals = self.config.structure.signals()  # fixed for the flight
        missing = set(self._signals) - set(SUPPLIED_SIGNALS)
        if missing:
            raise ValueError(f"twin model needs signals the flight computer cannot supply: "
                             f"{sorted(missing)}; it supplies {SUPPLIED_SIGNALS}")
        start = mission.initial
        self.controller = controller if controller is not None else make_controller(
            self.config.controller, self.published, altitude_ft=start.altitude_ft,
            speed_fps=start.speed_fps)
        self.estimator = Estimator(self.config.estimator)
        self.twin = DigitalTwin(self.config.structure, self.published.aero, self.config.twin)
        self.clock = clock
        self.counters = FlightComputerCounters()
        trim_inputs = self.controller.trim_inputs
        self.command = (float(trim_inputs[0]), float(trim_inputs[1]))
        self._next_control_us = 0
        self._centre = CentredPitchAcceleration(self.config.qdot_half_window,
                                                self.config.qdot_order)
        self._block: list = []
        #: elevator delay of the twin's model, µs (0: none), and the servo positions
        #: (t_us, δe, Φ) of the last frames, for δe(t − τ) and the delay compensation
        self._delay_us = round(self.config.structure.elevator_delay_s * 1e6)
        self._times: collections.deque = collections.deque(maxlen=ELEVATOR_HISTORY_FRAMES)
        self._positions: collections.deque = collections.deque(maxlen=ELEVATOR_HISTORY_FRAMES)
        self._status = 0
        self._last_info: dict = {}
        self._last_solve_ms = math.nan
        self.estimate: Estimate | None = None
        #: what the last control update's telemetry is built from (:attr:`telemetry`), and
        #: the telemetry once built
        self._telemetry_inputs: tuple | None = None
        self._telemetry: OnboardTelemetry | None = None
        #: (twin estimate, its model): :meth:`twin_model` of the last twin estimate
        self._twin_model: tuple | None = None
        #: the twin structure last found to have no increment (:meth:`twin_model`)
        self._no_increment: ModelStructure | None = None

    # ------------------------------------------------------------------ elevator delay
    def _delayed_elevator(self, t_us: int) -> float | None:
        """The servo's δe at ``t_us`` − τ (the frame nearest to it), as the aerodynamics sees
        it at ``t_us``; None while the history does not reach back that far."""
        times = self._times
        target = t_us - self._delay_us
        if not times or times[0] > target:
            return None
        i = bisect.bisect_left(times, target)
        if i == len(times) or (i > 0 and target - times[i - 1] <= times[i] - target):
            i -= 1
        return self._positions[i][0]

    def _committed(self, t_us: int) -> Committed | None:
        """The servo positions of the frames in [t − τ, t): what the aerodynamics sees over
        [t, t + τ) whatever is commanded now. None without a delay or history."""
        if not self._delay_us or not self._times:
            return None
        times = self._times
        first = bisect.bisect_left(times, t_us - self._delay_us)
        last = bisect.bisect_left(times, t_us)
        if first == 0 and times[0] > t_us - self._delay_us or last <= first:
            return None
        held = [self._positions[i] for i in range(first, last)]
        return Committed(step_s=self._delay_us * 1e-6 / len(held),
                         elevators=tuple(p[0] for p in held), phis=tuple(p[1] for p in held))

    def _until_applied(self, est: Estimate) -> Committed:
        """What the aerodynamics sees before a command computed now reaches it: the command
        is first flown one frame later (answered to the next frame), so over [t, t + T)
        (T the frame period) the servo is still driven by the command in force; it is taken
        to hold its position of now, ``est.elevator``, ``est.phi`` (a 4 ms approximation:
        the servo moves little in a frame). With an elevator delay τ, the positions of the
        frames in [t − τ, t) (:meth:`_committed`) come first, so the whole window is
        [t − τ, t + T) seen over [t, t + τ + T). The controller then computes the command for
        the state predicted T (or τ + T) ahead."""
        period_us = self.config.frame_period_us
        # (the command in force where a position is not known)
        elevator = est.elevator if math.isfinite(est.elevator) else self.command[1]
        phi = est.phi if math.isfinite(est.phi) else self.command[0]
        held = self._committed(est.t_us) if self._delay_us else None
        if held is None:
            return Committed(step_s=period_us * 1e-6, elevators=(elevator,), phis=(phi,))
        elevators = (*held.elevators, elevator)
        return Committed(step_s=(self._delay_us + period_us) * 1e-6 / len(elevators),
                         elevators=elevators, phis=(*held.phis, phi))

    # ------------------------------------------------------------------ twin
    def _twin_samples(self, est: Estimate) -> dict[str, float] | None:
        """α, δe and the extra signals the twin's structure needs, at this estimate (δe as
        the aerodynamics sees it: τ late for a model with an elevator delay); None when that
        δe is not known yet."""
        elevator = est.elevator
        if self._delay_us:
            elevator = self._delayed_elevator(est.t_us)
            if elevator is None:
                return None
        values = {"alpha": est.alpha, "elevator": elevator}
        signals = self._signals
        if "qhat" in signals:
            values["qhat"] = est.q * self.published.geometry.mean_chord / (2 * est.V)
        if "mach" in signals:
            values["mach"] = est.V / atmosphere.speed_of_sound(est.h, self.published.atmosphere)
        if "qbar" in signals:  # q̄ = ½ρ(h)V², in units of 1000 psf
            values["qbar"] = (0.5 * float(atmosphere.density(est.h, self.published.atmosphere))
                              * est.V**2 / QBAR_UNIT_PSF)
        return values

    def _feed_twin(self, est: Estimate, frame: SensorFrame) -> None:
        """One coefficient sample for the twin, measured as follows (choices measured in
        closed loop on the paper's flight, see the issue-3 notes):

        * C_L, C_D from the raw accelerometer less its estimated bias (the smoothed specific
          force lags and biased C_D by a few per cent);
        * C_M from the centred derivative of the estimated pitch rate
          (:class:`onboard.reconstruction.CentredPitchAcceleration`): every quantity of a
          sample is that of the frame at the centre of the differentiator's window, so α, δe,
          C_L, C_D and C_M line up without a lag to guess;
        * block averages of ``TWIN_AVERAGE_FRAMES`` frames (250 Hz → 50 Hz) go to the twin.
        """
        # (in plain floats: the same IEEE operations as the arrays, so the same bits; tested)
        force = None
        if frame.imu is not None:
            fx, fy, fz = np.asarray(frame.imu.specific_force_b, dtype=float).tolist()
            if math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz):
                bias_x, _, bias_z = est.accel_bias_b.tolist()
                force = (fx - bias_x, fz - bias_z)
        if force is None:
            fx, _, fz = est.specific_force_b.tolist()
            force = (fx, fz)
        centred = self._centre.push(est.t_us, est.q, (est, force))
        if centred is None:
            return
        (est, (fx, fz)), qdot, _ = centred
        # reconstruct(...) on one sample (f_y is not used)
        cl, cd, cm = reconstruct_scalar(est.alpha, est.h, est.V, qdot, fx, fz, est.phi,
                                        self.published)
        if not (math.isfinite(cl) and math.isfinite(cd) and math.isfinite(cm)):
            return
        values = self._twin_samples(est)
        if values is None:
            return
        self._block.append((values, cl, cd, cm))
        if len(self._block) < TWIN_AVERAGE_FRAMES:
            return
        block, self._block = self._block, []
        mean = {n: self._mean([b[0][n] for b in block]) for n in block[0][0]}
        cl_m, cd_m, cm_m = (self._mean([b[i] for b in block]) for i in (1, 2, 3))
        alpha, elevator = mean.pop("alpha"), mean.pop("elevator")
        self.twin.add_sample(est.t_us * 1e-6, alpha, elevator, cl_m, cd_m, cm_m, mean)
        self.counters.twin_samples += 1

    @staticmethod
    def _mean(values: list[float]) -> float:
        """``float(np.mean(values))`` of a few floats: numpy adds from 0 left to right below
        8 values (its pairwise summation starts at 8), then divides by n; the same (tested)."""
        n = len(values)
        if n >= 8:
            return float(np.mean(values))
        total = 0.0
        for v in values:
            total += v
        return float(total / n)

    def twin_model(self) -> tuple[VehicleParameters, ModelIncrement | None] | None:
        """(vehicle, increment): the twin's model as the MPSP predicts with it, the published
        coefficients in ``vehicle`` and an augmented structure's other terms in ``increment``
        (:class:`onboard.twin.ModelIncrement`; None for the published structure)."""
        estimate = self.twin.estimate
        if estimate is None:
            return None
        last = self._twin_model
        if last is not None and last[0] is estimate:  # (an estimate is frozen)
            return last[1]
        # (the increment plan of a structure is fixed: the flight's structure, once found to
        # have no terms beyond the published ones, is not asked again)
        structure = estimate.structure
        increment = None if structure is self._no_increment else ModelIncrement.of(
            estimate, self.published)
        if increment is None:
            self._no_increment = structure
        model = (self.published.with_aero(estimate.base_aero), increment)
        self._twin_model = (estimate, model)
        return model

    # ------------------------------------------------------------------ one frame
    def answer(self, t_us: int) -> ActuatorCommand:
        """The answer to the sensor frame stamped ``t_us``: the command in force, computed by
        the updates of the frames before it (the trim command before the first update).
        Send it first, then call :meth:`update` with the frame."""
        phi, elevator = self.command
        # ActuatorCommand(t_us=t_us, phi=phi, elevator=elevator, lockstep=True), built at once
        return _frozen(ActuatorCommand, t_us=t_us, phi=phi, elevator=elevator, lockstep=True)

    def step(self, frame: SensorFrame) -> ActuatorCommand:
        """:meth:`answer` to ``frame``, then :meth:`update` with it; returns the answer (the
        in-process sequence, the same as the flight computer process's)."""
        command = self.answer(frame.t_us)
        self.update(frame)
        return command

    def update(self, frame: SensorFrame) -> None:
        """The work of one frame, after its answer: the estimator fuses the frame, the twin is
        fed and, every control period, solved, and the controller computes the command the
        next answer carries (:attr:`command`)."""
        self.counters.frames += 1
        est = self.estimator.update(frame)
        self.estimate = est
        if self._delay_us and (not self._times or est.t_us > self._times[-1]):
            # (an out-of-order frame is ignored by the estimator: its estimate keeps the last
            # time, and adds nothing here)
            self._times.append(est.t_us)
            self._positions.append((est.elevator, est.phi))
        trusted = not (int(est.flags) & _UNTRUSTED_BITS)
        if trusted:
            self._feed_twin(est, frame)
        else:
            self._centre.reset()
            self._block = []
        if frame.t_us >= self._next_control_us:
            self._next_control_us = frame.t_us + self.config.control_period_us
            self._control(est, trusted)

    def _control(self, est: Estimate, trusted: bool) -> None:
        t = est.t_us * 1e-6
        self.counters.control_updates += 1
        twin = self.twin.solve(t) if len(self.twin) else None
        status = self._status & STATUS_CHANGE
        if twin is not None and twin.change_detected:
            status |= STATUS_CHANGE
        if self.config.controller == "dt-mpsp" and twin is not None and (
                twin.all_informative or self._after_change(t)):
            model = self.twin_model()
            if model is not None:
                self.controller.update_model(*model)
                status |= STATUS_TWIN_IN_USE
        if not trusted:
            self.counters.holds += 1
            status |= STATUS_HOLD
        else:
            started = self.clock() if self.clock else None
            committed = (self._until_applied(est) if self.config.compensate_latency
                         else self._committed(est.t_us) if self._delay_us else None)
            if committed is not None:
                phi, elevator, info = self.controller.command(
                    est.rigid_state, t, self.mission, committed=committed)
            else:
                phi, elevator, info = self.controller.command(est.rigid_state, t, self.mission)
            if started is not None:
                elapsed = self.clock() - started
                self.counters.solve_times_s.add(elapsed)
                self._last_solve_ms = elapsed * 1e3
            if not info.get("success", True) or info.get("fallback"):
                self.counters.mpsp_failures += 1
                status |= STATUS_MPSP_FAILED
            excitation = self.config.excitation.value(t)
            if excitation:
                status |= STATUS_EXCITING
            limit = math.radians(30.0)
            elevator = min(max(elevator + excitation, -limit), limit)
            self.command = (float(phi), float(elevator))
            self._last_info = info
        self._status = status
        # the telemetry is built when it is read (:attr:`telemetry`): the shell of ``hfv run``
        # sends one every ``telemetry_every`` updates, ``hfv sim`` only reads it to record
        self._telemetry_inputs = (est, twin, self._last_solve_ms,
                                  int(self._last_info.get("iterations", 0)), status)
        self._telemetry = None

    @property
    def telemetry(self) -> OnboardTelemetry | None:
        """The onboard telemetry of the last control update (None before the first): the
        estimate, the twin's coefficients and what the controller did. Built on first read
        from what that update left (the same object as if built then)."""
        if self._telemetry is None and self._telemetry_inputs is not None:
            self._telemetry = self._make_telemetry(*self._telemetry_inputs)
        return self._telemetry

    def _after_change(self, t: float) -> bool:
        """True from ``TWIN_AFTER_CHANGE_S`` after the twin's last detected change on."""
        changes = self.twin.changes
        return bool(changes) and t - changes[-1].t_detected >= TWIN_AFTER_CHANGE_S

    def _make_telemetry(self, est: Estimate, twin, solve_ms: float, iterations: int,
                        status: int) -> OnboardTelemetry:
        if twin is not None:
            names = AeroCoefficients.names()
            values = np.array([twin.values.get(n, math.nan) for n in names])
            sig = np.array([twin.sigmas.get(n, math.nan) for n in names])
            informative = sum(1 << i for i, c in enumerate(CHANNELS) if twin.informative[c])
            change = bool(twin.change_detected)
        else:
            values = self.published.aero.as_array()
            sig = np.full(12, math.nan)
            informative, change = 0, False
        state = np.array([est.h, est.V, est.alpha, est.theta, est.q, est.qdot, est.gamma])
        return OnboardTelemetry(
            t_us=est.t_us, estimate=state, estimate_sigma=est.sigma[[E.H, E.V, E.ALPHA,
                                                                    E.THETA, E.Q, E.QDOT,
                                                                    E.GAMMA]],
            estimate_flags=int(est.flags), twin=values, twin_sigma=sig,
            informative=informative, change_detected=change, solve_ms=solve_ms,
            iterations=iterations, status=status)


def configure(config: FlightComputerConfig, excitation_deg: float | None = None,
              twin_model: str | None = None) -> FlightComputerConfig:
    """``config`` with the user's options (``--excitation-deg``, ``--twin-model FILE``) applied;
    raises ValueError (or OSError for an unreadable file) with a clear message."""
    if excitation_deg is not None:
        if not (math.isfinite(excitation_deg) and excitation_deg >= 0):
            raise ValueError("--excitation-deg must be a finite number >= 0")
        config = dataclasses.replace(config, excitation=Excitation(excitation_deg))
    if twin_model:
        config = dataclasses.replace(config, structure=ModelStructure.load(twin_model))
    return config
