"""Flight controllers of the paper's comparison (DESIGN §4), selectable by name.

Every controller has the same interface, a pure core (no sockets, no clock; ``t`` is an
argument)::

    phi, elevator, info = controller.command(estimate_state, t, reference)
    controller.update_model(vehicle)

``estimate_state`` is the estimator's [h, V, α, θ, Q] (5 values) or the full 9-state vector
(the first five are used), internal units (ft, ft/s, rad, rad/s). ``reference`` is what
:func:`onboard.mpsp.reference_outputs` accepts: a :class:`hil.mission.Mission`, a callable of
time, or a constant [h_ref, V_ref]. The answer is the command for the plant, Φ and δe (rad),
already within Φ ∈ [0, 1.2] and δe ∈ ±30°, and a dict ``info`` for the log (plain numbers and
strings, plus the :class:`~onboard.mpsp.MpspResult` under ``"result"``).

All four fly the same structure: the inner pitch loop of :mod:`onboard.mpsp`
(δe = w − K·(x − x_K), designed once on the published model at the initial trim) and an MPSP
that plans Φ and the feed-forward w over 3 s on a *prediction model*. They differ only in
that model:

``"nominal-mpsp"``
    the published (wind-tunnel) model, never updated: ``update_model`` is counted and ignored.
``"dt-mpsp"``
    the digital twin's current model: the last vehicle given to ``update_model`` (the published
    model until the first update). The next ``command`` predicts with it.
``"loe-ftc"``
    the paper's comparison (its ref. [34]): it assumes the fault is a loss of elevator
    effectiveness, δe_real = ρ·δe_cmd with ρ = 0.6, from the fault time it is told
    (``fault_time_s``) on, and is otherwise designed on the published model. After that time its
    MPSP predicts with the published aerodynamics seeing 0.6·δe, and its inner loop is redesigned
    by the same LQR for that assumed elevator (K_α = −8.12, K_Q = −4.67 s instead of −6.16 and
    −3.47 s; used in the prediction and in the command path alike). ``update_model`` is ignored.
``"oracle-mpsp"``
    an evaluation bound: it is handed the true post-fault vehicle (``true_vehicle``) and the
    fault time by whoever builds it, and predicts with the published model before that time and
    the true one after. The twin never sees those coefficients.

Failure is a value: when an MPSP solve fails, the controller flies the previous plan shifted to
now (``info["fallback"]`` says so); with a non-finite state it holds its last command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil import trim
from hil.parameters import VehicleParameters, nominal
from onboard import mpsp
from onboard.mpsp import InnerLoop, Mpsp, MpspConfig, MpspResult, Reference

#: The names :func:`make_controller` accepts.
CONTROLLER_NAMES = ("nominal-mpsp", "dt-mpsp", "loe-ftc", "oracle-mpsp")
#: Elevator effectiveness the LOE-FTC assumes after the fault (the paper's ρ).
LOE_EFFECTIVENESS = 0.6


class Controller:
    """MPSP on a prediction model chosen by :meth:`prediction` (one subclass per name).

    ``vehicle`` is the published model the controller is designed on (default
    :func:`hil.parameters.nominal`); ``altitude_ft`` / ``speed_fps`` the design trim (the
    mission's initial condition); ``config`` the MPSP settings.
    """

    name = "controller"

    def __init__(self, vehicle: VehicleParameters | None = None, *,
                 altitude_ft: float = 85_000.0, speed_fps: float = 7702.08,
                 config: MpspConfig | None = None):
        self.published = vehicle if vehicle is not None else nominal()
        result = trim.trim(altitude_ft, speed_fps, self.published)
        if not result.success:
            raise ValueError(f"{self.name}: no trim at {altitude_ft} ft, {speed_fps} ft/s")
        self.design_trim = result
        self.inner_loop = mpsp.design_inner_loop(self.published, altitude_ft, speed_fps)
        # at the design trim x = x_K, so the feed-forward that holds it is δe_trim
        self.trim_inputs = result.inputs.copy()
        self.mpsp = Mpsp(self.inner_loop, self.trim_inputs, config)
        # the compiled kernels loaded here, not in the first command (a few tenths of a s)
        self.mpsp.prepare(result.state, self.published)
        self.model_updates = 0
        #: coefficient increments of an augmented twin model (dt-mpsp only), or None
        self.increment = None
        self._last_command = (float(result.inputs[0]), float(result.inputs[1]))

    # -- what differs between the controllers ---------------------------------------------
    def prediction(self, t: float) -> tuple[VehicleParameters, float, InnerLoop, str]:
        """(vehicle, elevator effectiveness, inner loop, label) to predict with at ``t``."""
        return self.published, 1.0, self.inner_loop, "published"

    def update_model(self, vehicle: VehicleParameters, increment=None) -> None:
        """A new model from the digital twin. Ignored here (counted)."""
        _check_vehicle(vehicle)
        self.model_updates += 1

    # -- the common command path -----------------------------------------------------------
    def reset(self) -> None:
        """Forget the warm start (a new flight)."""
        self.mpsp.reset()
        self._last_command = (float(self.trim_inputs[0]), float(self.trim_inputs[1]))

    def command(self, estimate_state, t: float, reference: Reference,
                committed: Committed | None = None) -> tuple[float, float, dict[str, Any]]:
        """Φ and δe (rad) for the plant at time ``t`` (s), and an info dict for the log.

        ``committed``: the actuator positions the aerodynamics will still see before this
        command reaches it (an elevator delay, :class:`Committed`). The state is then
        predicted through them on this controller's prediction model
        (:func:`onboard.mpsp.predict_through_committed`) and the command computed for that
        state at ``t + committed.duration_s``; ``info["predicted_ahead_s"]`` says by how much.
        """
        x = np.asarray(estimate_state, dtype=float).ravel()
        if x.size not in (mpsp.N_RIGID, 9):
            raise ValueError(f"{self.name}: the state must have 5 or 9 values, got {x.size}")
        x = x[:mpsp.N_RIGID]
        ahead = 0.0
        finite = all(map(math.isfinite, x.tolist()))  # (np.all(np.isfinite(x)), 5 floats)
        if committed is not None and committed.duration_s > 0.0 and finite:
            vehicle, effectiveness, _, _ = self.prediction(t)
            x = mpsp.predict_through_committed(
                x, vehicle, committed.step_s, committed.elevators, committed.phis,
                elevator_effectiveness=effectiveness, increment=self.increment)
            ahead = committed.duration_s
            t = t + ahead
            finite = all(map(math.isfinite, x.tolist()))
        vehicle, effectiveness, loop, label = self.prediction(t)
        result = self.mpsp.solve(x, t, reference, vehicle,
                                 elevator_effectiveness=effectiveness, inner_loop=loop,
                                 increment=self.increment)
        phi_plan, w = (float(v) for v in result.controls[0])
        fallback = None
        if finite and math.isfinite(phi_plan) and math.isfinite(w):
            lo, hi = self.mpsp.config.phi_bounds
            phi = min(max(phi_plan, lo), hi)
            elevator = loop.elevator_of_state(x, w)  # (= float(loop.elevator(x, w)))
            if not result.success:
                fallback = "previous plan (MPSP failed)"
        else:
            phi, elevator = self._last_command
            w = math.nan
            fallback = "last command held (non-finite state)"
        self._last_command = (phi, elevator)
        info = _info(self.name, label, effectiveness, result, w, fallback, self.model_updates)
        info["predicted_ahead_s"] = ahead
        return phi, elevator, info


@dataclass(frozen=True)
class Committed:
    """Actuator positions already on their way to the aerodynamics, oldest first, each held
    for ``step_s`` (s): ``elevators`` (rad, servo positions) and ``phis`` (throttle), one per
    step. ``duration_s`` = ``step_s`` × their number."""

    step_s: float
    elevators: tuple[float, ...]
    phis: tuple[float, ...]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.step_s) and self.step_s > 0.0):
            raise ValueError(f"Committed.step_s must be > 0, got {self.step_s}")
        if len(self.elevators) != len(self.phis):
            raise ValueError("Committed: one phi per elevator position")

    @property
    def duration_s(self) -> float:
        return self.step_s * len(self.elevators)


class NominalMpsp(Controller):
    """MPSP on the published model, never updated."""

    name = "nominal-mpsp"


class DigitalTwinMpsp(Controller):
    """MPSP on the digital twin's current model (the last ``update_model``)."""

    name = "dt-mpsp"

    def __init__(self, vehicle: VehicleParameters | None = None, **kwargs):
        super().__init__(vehicle, **kwargs)
        self.model = self.published

    def update_model(self, vehicle: VehicleParameters, increment=None) -> None:
        """Predict with ``vehicle`` (and, for an augmented twin model, the coefficient
        ``increment`` of its extra terms, :class:`onboard.twin.ModelIncrement`) from the next
        command on."""
        self.model = _check_vehicle(vehicle)
        self.increment = increment
        self.model_updates += 1

    def prediction(self, t):
        label = "twin" if self.model_updates else "published"
        return self.model, 1.0, self.inner_loop, label


class LoeFtc(Controller):
    """The paper's comparison: a loss of elevator effectiveness assumed after ``fault_time_s``.

    ``fault_time_s`` None means no fault has been declared yet (:meth:`declare_fault`).
    """

    name = "loe-ftc"

    def __init__(self, vehicle: VehicleParameters | None = None, *,
                 fault_time_s: float | None = None,
                 effectiveness: float = LOE_EFFECTIVENESS, **kwargs):
        super().__init__(vehicle, **kwargs)
        if not 0.0 < effectiveness <= 1.0:
            raise ValueError(f"loe-ftc: effectiveness must be in (0, 1], got {effectiveness}")
        self.effectiveness = float(effectiveness)
        self.fault_time_s = fault_time_s
        trim_state = self.design_trim.state
        self.loe_loop = mpsp.design_inner_loop(self.published, float(trim_state[0]),
                                               float(trim_state[1]),
                                               elevator_effectiveness=self.effectiveness)

    def declare_fault(self, time_s: float) -> None:
        """The fault is known to have happened at ``time_s``."""
        self.fault_time_s = float(time_s)

    def prediction(self, t):
        if self.fault_time_s is not None and t >= self.fault_time_s:
            return self.published, self.effectiveness, self.loe_loop, "published, LOE 0.6"
        return self.published, 1.0, self.inner_loop, "published"


class OracleMpsp(Controller):
    """Evaluation bound: the true post-fault model after ``fault_time_s`` (always, if None)."""

    name = "oracle-mpsp"

    def __init__(self, vehicle: VehicleParameters | None = None, *,
                 true_vehicle: VehicleParameters | None = None,
                 fault_time_s: float | None = None, **kwargs):
        if true_vehicle is None:
            raise ValueError("oracle-mpsp needs true_vehicle= (the true post-fault vehicle)")
        super().__init__(vehicle, **kwargs)
        self.true_vehicle = _check_vehicle(true_vehicle)
        self.fault_time_s = fault_time_s

    def prediction(self, t):
        if self.fault_time_s is None or t >= self.fault_time_s:
            return self.true_vehicle, 1.0, self.inner_loop, "true"
        return self.published, 1.0, self.inner_loop, "published"


_CLASSES = {cls.name: cls for cls in (NominalMpsp, DigitalTwinMpsp, LoeFtc, OracleMpsp)}


def make_controller(name: str, vehicle: VehicleParameters | None = None,
                    **kwargs) -> Controller:
    """The controller called ``name`` (one of :data:`CONTROLLER_NAMES`).

    Keyword arguments go to its constructor: ``altitude_ft``, ``speed_fps``, ``config`` for
    all; ``fault_time_s`` and ``effectiveness`` for ``loe-ftc``; ``true_vehicle`` (required)
    and ``fault_time_s`` for ``oracle-mpsp``. Raises ValueError for an unknown name, listing
    the valid ones.
    """
    try:
        cls = _CLASSES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown controller {name!r}; valid controllers: "
                         f"{', '.join(CONTROLLER_NAMES)}") from None
    return cls(vehicle, **kwargs)


def _check_vehicle(vehicle) -> VehicleParameters:
    if not isinstance(vehicle, VehicleParameters):
        raise TypeError(f"expected a VehicleParameters, got {type(vehicle).__name__}")
    return vehicle


def _info(name: str, label: str, effectiveness: float, result: MpspResult, w: float,
          fallback: str | None, updates: int) -> dict[str, Any]:
    # (np.max(np.abs(error[:, k])) of the (M, 2) error in Python floats: the same maximum)
    rows = result.output_error.tolist()
    finite = bool(rows) and all(math.isfinite(v) for row in rows for v in row)
    return {
        "controller": name,
        "model": label,
        "elevator_effectiveness": effectiveness,
        "success": bool(result.success),
        "converged": bool(result.converged),
        "relaxed": bool(result.relaxed),
        "iterations": int(result.iterations),
        "message": result.message,
        "fallback": fallback,
        "feedforward": w,
        "phi_plan": float(result.controls[0, 0]),
        "altitude_error_ft": max(abs(row[0]) for row in rows) if finite else math.nan,
        "speed_error_fps": max(abs(row[1]) for row in rows) if finite else math.nan,
        "fixed_at_bounds": int(result.fixed_at_bounds),
        "path_active": int(result.path_active),
        "model_updates": updates,
        "result": result,
    }
