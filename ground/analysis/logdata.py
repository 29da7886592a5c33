"""Read a run back from its tlog: truth, onboard telemetry, commands, measured data, acks.

Everything ``hfv run`` reports and plots is computed from the log (issue 4: "figures come
from the log, not from memory of the run"). Internal units in the arrays (ft, ft/s, rad),
converted from the wire by :mod:`hil.wire` decoders.

Only records from their expected source are used (docs/protocol.md §11, "Readers"; the
table is :data:`ground.telemetry_log.READ_SOURCES`): truth from the plant's truth component
(1, 26), signed on the command link when the log's truth is signed at all; the flight
computer's telemetry and commands from (1, 1); acks from the plant's command-link side
(1, 27). A record from another source, with a time or a value out of range (NaN, infinite, beyond
:data:`ground.telemetry_log.VALUE_LIMIT`) or that the wire decoder refuses is counted in
:attr:`RunData.refused` by reason, never raised and never used.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ground.telemetry_log import iter_messages, refusal_of, signing_link_id
from hil import wire
from hil.evaluation import TrackingStatistics, coefficient_nrmse, percentiles_ms
from hil.parameters import AeroCoefficients
from hil.state import S


@dataclass
class RunData:
    truth_t: np.ndarray  # s (simulation time)
    truth_state: np.ndarray  # (n, 9)
    truth_inputs: np.ndarray  # (n, 2): Φ, δe seen by the aerodynamics
    truth_aero: np.ndarray  # (n, 12)
    onboard_t: np.ndarray
    onboard_estimate: np.ndarray  # (n, 7): h, V, α, θ, Q, Q̇, γ
    onboard_twin: np.ndarray  # (n, 12)
    onboard_solve_ms: np.ndarray
    onboard_status: np.ndarray
    command_t: np.ndarray
    commands: np.ndarray  # (n, 2): Φ, δe commanded
    raw_alpha_t: np.ndarray  # from forwarded ODOMETRY: θ − γ
    raw_alpha: np.ndarray
    acks: list = field(default_factory=list)  # (wall µs, command, result)
    #: records of the kinds read here that were not used, by reason (module docstring)
    refused: dict = field(default_factory=dict)


def read_run(path) -> RunData:
    """Parse a tlog written by ``hfv ground listen``; raises ValueError if it has no usable
    truth. Records not from their expected source, out of range or undecodable are counted
    in ``refused`` (module docstring)."""
    truth, onboard, commands, raw, acks = [], [], {}, {}, []
    refused: Counter = Counter()
    signed_truth = unsigned_truth = 0
    for stamp, msg in iter_messages(path, {"DEBUG_FLOAT_ARRAY", "HIL_ACTUATOR_CONTROLS",
                                           "ODOMETRY", "COMMAND_ACK"}):
        kind = msg.get_type()
        reason = refusal_of(msg)
        if reason is not None:
            refused[reason] += 1
            continue
        try:
            if kind == "DEBUG_FLOAT_ARRAY" and msg.name == wire.TRUTH_NAME:
                signed = signing_link_id(msg) is not None
                signed_truth += signed
                unsigned_truth += not signed
                truth.append((signed, wire.decode_truth(msg)))
            elif kind == "DEBUG_FLOAT_ARRAY" and msg.name == wire.ONBOARD_NAME:
                onboard.append(wire.decode_onboard(msg))
            elif kind == "HIL_ACTUATOR_CONTROLS":
                c = wire.decode_actuator_command(msg)
                commands[c.t_us] = (c.phi, c.elevator)
            elif kind == "ODOMETRY":
                nav = wire.decode_odometry(msg)
                v_n, _, v_d = nav.velocity_ned
                raw[nav.t_us] = nav.pitch - math.atan2(-v_d, v_n)
            elif kind == "COMMAND_ACK":
                acks.append((stamp, int(msg.command), int(msg.result)))
        except (wire.WireError, ValueError, OverflowError, TypeError):
            refused["undecodable"] += 1
    if signed_truth and unsigned_truth:
        # the plant signs its truth on a keyed command link: unsigned ones are not its
        refused["unsigned_truth_in_signed_log"] += unsigned_truth
        truth = [(s, t) for s, t in truth if s]
    if not truth:
        raise ValueError(f"{path}: no truth stream (DEBUG_FLOAT_ARRAY 'truth' from the plant) "
                         f"in the log" + (f"; refused records: {dict(refused)}" if refused
                                          else ""))
    # a sample may be logged twice (both directions of a link); keep one per time, in order
    truth = [t for _, t in sorted({t.t_us: (t.t_us, t) for _, t in truth}.values(),
                                  key=lambda pair: pair[0])]
    onboard = [t for _, t in sorted({t.t_us: (t.t_us, t) for t in onboard}.values(),
                                    key=lambda pair: pair[0])]
    ct = sorted(commands)
    rt = sorted(raw)
    return RunData(
        truth_t=np.array([t.t_us for t in truth]) * 1e-6,
        truth_state=np.array([t.state for t in truth]),
        truth_inputs=np.array([t.inputs for t in truth]),
        truth_aero=np.array([t.aero for t in truth]),
        onboard_t=np.array([t.t_us for t in onboard]) * 1e-6,
        onboard_estimate=np.array([t.estimate for t in onboard]).reshape(-1, 7),
        onboard_twin=np.array([t.twin for t in onboard]).reshape(-1, 12),
        onboard_solve_ms=np.array([t.solve_ms for t in onboard]),
        onboard_status=np.array([t.status for t in onboard]),
        command_t=np.array(ct) * 1e-6, commands=np.array([commands[t] for t in ct]).reshape(-1, 2),
        raw_alpha_t=np.array(rt) * 1e-6, raw_alpha=np.array([raw[t] for t in rt]),
        acks=acks, refused=dict(sorted(refused.items())))


def summarise(run: RunData, mission, fault_time_s: float | None, nrmse_delay_s: float = 1.5
              ) -> dict:
    """The keys of ``hfv sim``'s summary, computed from the log."""
    scenario_like = type("M", (), {"initial": mission.initial, "commands": mission.commands,
                                   "faults": ()})()
    tracking = TrackingStatistics(scenario_like)
    tracking.fault_us = None if fault_time_s is None else round(fault_time_s * 1e6)
    for t, x in zip(run.truth_t, run.truth_state, strict=True):
        tracking.add_state(round(t * 1e6), x)
    summary = tracking.summary()

    def truth_at(t):
        return int(np.argmin(np.abs(run.truth_t - t)))

    def twin_nrmse_at(t):
        if run.onboard_t.size == 0:
            return None
        k = int(np.argmin(np.abs(run.onboard_t - t)))
        if abs(run.onboard_t[k] - t) > 0.05:
            return None
        estimate = AeroCoefficients.from_array(run.onboard_twin[k])
        return coefficient_nrmse(estimate, AeroCoefficients.from_array(
            run.truth_aero[truth_at(run.onboard_t[k])]))

    alpha_err, raw_err = [], []
    truth_by_t = {round(t * 1e6): x for t, x in zip(run.truth_t, run.truth_state, strict=True)}
    for t, e in zip(run.onboard_t, run.onboard_estimate, strict=True):
        x = truth_by_t.get(round(t * 1e6))
        if x is not None and t >= 1.0:
            alpha_err.append(e[2] - x[S.ALPHA])
    for t, a in zip(run.raw_alpha_t, run.raw_alpha, strict=True):
        x = truth_by_t.get(round(t * 1e6))
        if x is not None and t >= 1.0:
            raw_err.append(a - x[S.ALPHA])
    solve = run.onboard_solve_ms[np.isfinite(run.onboard_solve_ms)] * 1e-3
    return {
        "before_fault": summary.get("before_fault"),
        "after_fault": summary.get("after_fault"),
        "twin_nrmse_before_fault": (twin_nrmse_at(fault_time_s - 0.02)
                                    if fault_time_s is not None else None),
        "twin_nrmse_after_fault": (twin_nrmse_at(fault_time_s + nrmse_delay_s)
                                   if fault_time_s is not None else None),
        "mpsp_solve_ms": percentiles_ms(solve),
        "estimator_alpha_error_rms_deg": _rms_deg(alpha_err),
        "raw_alpha_error_rms_deg": _rms_deg(raw_err),
        "truth_samples": int(run.truth_t.size),
        "onboard_samples": int(run.onboard_t.size),
        "fault_acks": [{"command": c, "result": r} for _, c, r in run.acks],
        "log_records_refused": dict(run.refused),
    }


def _rms_deg(values) -> float:
    return math.degrees(float(np.sqrt(np.mean(np.square(values))))) if values else math.nan
