"""``hfv analyze LOG.tlog [--json] [--out DIR] [--model FILE] [--write-model FILE]``: from the
residual of the declared model to the effect it lacks (DESIGN §5, issue 5).

Reads only the measured data of the log (docs/protocol.md §4, §5, §7): HIL_SENSOR, ODOMETRY,
ACTUATOR_OUTPUT_STATUS and HIL_ACTUATOR_CONTROLS. The truth stream and the onboard telemetry
are never read. Then:

* every frame goes through :class:`onboard.estimator.Estimator` (the onboard's own filter);
  frames whose estimate is not trusted are skipped;
* C_L, C_D from the raw accelerometer less the estimated bias, C_M from Q̇ = the centred
  difference of the estimated pitch rate (zero phase: the analysis is offline;
  :func:`prepare` says why not the Kalman filter's own, lagging Q̇), through
  :func:`onboard.reconstruction.reconstruct`; every signal is taken at its own frame (no
  alignment shift), and blocks of ``TWIN_AVERAGE_FRAMES`` frames are averaged (250 Hz →
  50 Hz), each block placed so that the navigation update is its frame ``NAV_POSITION``;
  δe delayed by any τ between frames (:class:`DelayedElevator`) for the delay candidate;
* the declared model (published structure, or ``--model``) is fitted per channel, and the
  residual diagnosed and explained by :mod:`ground.analysis.effects` (the candidate library;
  names in docs/effects.md), all channels together (the elevator delay is shared by them).

Held-out data: every third 1 s block (33 %) is kept out of the fit and of the selection;
``heldout_rms_*`` is the error of the fitted models on it.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from scipy import signal

from ground.analysis import effects, segments, sensor_bias
from ground.telemetry_log import (
    ONBOARD_SOURCE,
    PLANT_SOURCE,
    TlogError,
    iter_messages,
    refusal_of,
    source_of,
)
from hil import atmosphere, wire
from hil.actuators import ActuatorParameters
from hil.arguments import check_new_folder, finite_number, writable_file
from hil.measurements import ActuatorSaturation
from hil.parameters import nominal
from hil.progress import SimTimeBar, StepsBar
from onboard.estimator import Estimator

# the flight computer's alignment, averaging, trust test and the signals it can feed the twin
from onboard.flight_computer import (
    SUPPLIED_SIGNALS,
    TWIN_AVERAGE_FRAMES,
    UNTRUSTED,
)
from onboard.reconstruction import reconstruct
from onboard.twin import CHANNELS, ModelStructure

MEASURED_TYPES = ("HIL_SENSOR", "ODOMETRY", "ACTUATOR_OUTPUT_STATUS", "HIL_ACTUATOR_CONTROLS")
#: HIL_SENSOR fields the analysis needs (bits of fields_updated, docs/protocol.md §4).
NEEDED_SENSOR_BITS = {"xacc": 1, "zacc": 4, "ygyro": 16, "abs_pressure": 512,
                      "diff_pressure": 1024, "pressure_alt": 2048, "temperature": 4096}
#: Samples before this time are left out: the estimator's start-up and the climb transient
#: (elevator at its limit) give model-independent errors of C_M up to 0.1 (measured); the
#: flight computer's twin holds its change detector off for the same 3 s.
SKIP_S = 3.0
HELDOUT_BLOCK_S = 1.0
HELDOUT_EVERY = 3
MIN_SAMPLES = 100
#: Fewest decoded frames worth estimating from (the 50 Hz samples need 5 frames each).
MIN_FRAMES = TWIN_AVERAGE_FRAMES * MIN_SAMPLES
#: Position (0…4) of the navigation update (50 Hz) inside each 5-frame averaging block. The
#: estimated pitch rate steps at each navigation update (its pitch-rate correction), and a
#: block's Q̇ is the secant of that rate over the block (:func:`prepare`), so the block phase
#: matters. Measured on two clean 40 s flights with a 5° multisine (seeds 1, 2): the
#: declared C_M fit's training RSS is 3.53e-2 / 3.70e-2 with the update at position 0
#: (the block's secant then starts and ends half-way across an update: the same step at both
#: ends), 3.97e-2 / 3.96e-2 at 4, 4.63e-2 / 4.45e-2 at 3 (the position kept for the Kalman
#: filter's Q̇ before issue 14.1), 4.70e-2 / 4.88e-2 at 1; C_M,q forced into the fit is 0
#: within 1σ (±2) at every position.
NAV_POSITION = 0
#: Cut-off (Hz) of the zero-phase low-pass (4th-order Butterworth, forward and back) that
#: every per-frame signal goes through before the blocks (:func:`prepare`): Q̂ before its
#: difference, α, δe, V, h, Φ and the specific force. The same filter on both sides of the
#: model, so it moves no timing and no coefficient; it removes the noise of the
#: differentiated Q̂ above the dynamics (short period ≈ 1 Hz, multisine ≤ 1.15 Hz, bending
#: modes 3.3 and 8.6 Hz) and below the 25 Hz Nyquist of the 50 Hz blocks, whose 5-frame
#: average alone passes 65 % at 25 Hz. Measured (40 s, 5° multisine, seed 1): C_M residual
#: RMS 6.2e-3 unfiltered (5.8e-3 of it in 10–25 Hz), 2.1e-3 at 10 Hz (3.7e-3 with the
#: Kalman filter's Q̇ before); C_M,η1 = 0.5 on the 15 s flights of tests/test_analyze.py,
#: seeds 1–4: found on 1 of 4 unfiltered, on 4 of 4 at 10 Hz (F 47–131).
LOWPASS_HZ = 10.0


class AnalysisInputError(ValueError):
    """The log lacks what the analysis needs (exit status 2)."""


# ------------------------------------------------------------------------------ reading


def measured_sources(messages) -> tuple[tuple[int, int], tuple[int, int]]:
    """(source of the measured data, source of the commands) to read in a log.

    A log of this project: the plant (1, 25) and the flight computer (1, 1), whatever else
    it holds. A log of another tool, which has no HIL_SENSOR from (1, 25): the source that
    sent the most HIL_SENSOR, and the one that sent the most HIL_ACTUATOR_CONTROLS."""
    sensors, controls = Counter(), Counter()
    for msg in messages:
        kind = msg.get_type()
        if kind == "HIL_SENSOR":
            sensors[source_of(msg)] += 1
        elif kind == "HIL_ACTUATOR_CONTROLS":
            controls[source_of(msg)] += 1
    if sensors[PLANT_SOURCE] or not sensors:
        return PLANT_SOURCE, ONBOARD_SOURCE
    measured = sensors.most_common(1)[0][0]
    commands = controls.most_common(1)[0][0] if controls else ONBOARD_SOURCE
    return measured, commands


def read_frames(path):
    """The measured sensor frames of a tlog, in time order (duplicates, e.g. a packet logged
    in both directions, are kept once), the number of frames that failed to decode, and the
    message counts.

    Each kind is read from one source only (:func:`measured_sources`): in a log of this
    project (docs/protocol.md §11, "Readers") the measured data from the plant (1, 25) and the
    commands from the flight computer (1, 1). Records from any other source, and records
    stamped beyond ``MAX_SIM_TIME_US``, are counted in ``counts["refused"]`` by reason,
    never used. Frames are decoded as a reader of measurements
    (``wire.decode_sensor_frame(measurements_only=True)``: body-frame ODOMETRY velocity,
    ACTUATOR_OUTPUT_STATUS with the positions only); where the saturation mask is missing it
    is inferred from the positions (:func:`infer_saturation`; ``counts["saturation_inferred"]``
    frames). Frames that fail are counted by reason in ``counts["decode_failures"]``
    (the decoder's message, which names the message and the field). Raises
    :class:`AnalysisInputError` naming the missing messages or fields, or when fewer than
    :data:`MIN_FRAMES` frames decode (with the failures by reason).
    """
    by_time: dict[int, dict[str, object]] = defaultdict(dict)
    counts = dict.fromkeys(MEASURED_TYPES, 0)
    refused: dict[str, int] = {}
    bits_seen = 0
    try:
        records = list(iter_messages(path, set(MEASURED_TYPES)))
    except (OSError, TlogError) as exc:
        raise AnalysisInputError(f"{path}: cannot read the log: {exc}") from exc
    measured, commands = measured_sources(msg for _, msg in records)
    for _, msg in records:
        kind = msg.get_type()
        expected = commands if kind == "HIL_ACTUATOR_CONTROLS" else measured
        reason = ("unexpected_source" if source_of(msg) != expected
                  else refusal_of(msg, check_source=False))
        if reason is not None:
            refused[reason] = refused.get(reason, 0) + 1
            continue
        t = int(msg.time_usec)
        if kind in by_time[t]:
            continue
        by_time[t][kind] = msg
        counts[kind] += 1
        if kind == "HIL_SENSOR":
            bits_seen |= int(msg.fields_updated)
    missing = [k for k in ("HIL_SENSOR", "ODOMETRY", "ACTUATOR_OUTPUT_STATUS") if not counts[k]]
    if counts["HIL_SENSOR"]:
        lacking = [f"HIL_SENSOR.{n}" for n, b in NEEDED_SENSOR_BITS.items() if not bits_seen & b]
        missing += lacking
    if missing:
        raise AnalysisInputError(
            f"{path}: the log lacks measured data the analysis needs: {', '.join(missing)} "
            f"(docs/protocol.md §4; found {', '.join(f'{k} ×{v}' for k, v in counts.items())})")
    counts["refused"] = refused
    frames, failures = [], Counter()
    for t in sorted(by_time):
        group = by_time[t]
        if "HIL_SENSOR" not in group:
            continue
        try:
            frames.append(wire.decode_sensor_frame(group.values(), measurements_only=True))
        except (wire.WireError, ValueError, OverflowError) as exc:  # counted, never raised
            failures[f"{type(exc).__name__}: {exc}"] += 1
    bad = sum(failures.values())
    counts["decode_failures"] = dict(failures.most_common())
    if len(frames) < MIN_FRAMES:
        why = (f"; {decode_failure_text(counts['decode_failures'], len(frames))}" if bad
               else f" (the log is {len(frames)} frames long: none failed to decode)")
        raise AnalysisInputError(
            f"{path}: {len(frames)} frames decoded: at least {MIN_FRAMES} are needed{why}")
    frames, counts["saturation_inferred"] = infer_saturation(frames)
    return frames, bad, counts


def decode_failure_text(failures: dict[str, int], decoded: int) -> str:
    """'N of M frames failed to decode: n × reason; …' (the reasons name the message and
    the field, :func:`read_frames`)."""
    bad = sum(failures.values())
    return (f"{bad} of {bad + decoded} frames failed to decode: "
            + "; ".join(f"{n} × {why}" for why, n in failures.items())
            + ' (docs/protocol.md §11, "Readers")')


#: Margins of :func:`infer_saturation`: a position within this of its limit is at the limit
#: (5× the servo position noise of hil/sensors.py, 0.02° and 1e-3); a servo rate above
#: this fraction of the rate limit is at the rate limit (the frame-to-frame rate's noise
#: is √2·0.02°/4 ms = 7 °/s, 0.07 of the 100 °/s limit).
ELEVATOR_LIMIT_MARGIN = math.radians(0.1)
PHI_LIMIT_MARGIN = 5e-3
RATE_LIMIT_FRACTION = 0.8


def infer_saturation(frames, limits: ActuatorParameters | None = None):
    """(frames, how many had their mask inferred): for frames whose ACTUATOR_OUTPUT_STATUS
    carried no saturation mask (``saturation`` None, a measurements-only log), the
    :class:`hil.measurements.ActuatorSaturation` bits inferred from the measured positions
    against ``limits`` (default: the published servo, :class:`hil.actuators.
    ActuatorParameters`): ELEVATOR_POSITION when |δe| ≥ limit − :data:`ELEVATOR_LIMIT_MARGIN`,
    ELEVATOR_RATE when |Δδe/Δt| from the previous position ≥ :data:`RATE_LIMIT_FRACTION` ×
    the rate limit, PHI_POSITION when Φ is within :data:`PHI_LIMIT_MARGIN` of Φ_min or Φ_max.
    The plant's own mask flags a clipped *command*, which the position reaches a servo lag
    (20 ms) later: the inferred mask flags the same blocks a little late."""
    limits = limits if limits is not None else ActuatorParameters()
    out, inferred, previous = [], 0, None
    for frame in frames:
        act = frame.actuators
        if act is not None and act.saturation is None:
            bits = 0
            if abs(act.elevator) >= limits.elevator_limit - ELEVATOR_LIMIT_MARGIN:
                bits |= ActuatorSaturation.ELEVATOR_POSITION
            if previous is not None and act.t_us > previous.t_us:
                rate = abs(act.elevator - previous.elevator) / ((act.t_us - previous.t_us) * 1e-6)
                if rate >= RATE_LIMIT_FRACTION * limits.elevator_rate_limit:
                    bits |= ActuatorSaturation.ELEVATOR_RATE
            if (act.phi <= limits.phi_min + PHI_LIMIT_MARGIN
                    or act.phi >= limits.phi_max - PHI_LIMIT_MARGIN):
                bits |= ActuatorSaturation.PHI_POSITION
            frame = dataclasses.replace(frame, actuators=dataclasses.replace(act, saturation=bits))
            inferred += 1
        if frame.actuators is not None:
            previous = frame.actuators
        out.append(frame)
    return out, inferred


def prepare(frames, vehicle=None, skip_s: float = SKIP_S, biases=None,
            elevator_delay_s: float = 0.0, end_s: float = math.inf, progress=None) -> dict:
    """Per-sample arrays: 50 Hz blocks of the trusted frames, every signal of the same instant.

    ``biases``: a :class:`ground.analysis.sensor_bias.BiasTracker` fed the estimator's bias
    states of every trusted frame (or None). ``elevator_delay_s``: a declared model's elevator
    delay, s: δe is taken that late throughout, between frames by the spline of
    :class:`DelayedElevator` (the delay candidate then tests a delay on top of it). Samples
    with ``skip_s`` ≤ t ≤ ``end_s`` are kept.

    Timing (issue 14.1): C_M needs Q̇. The Kalman filter's Q̇ is causal and lags the truth
    (13.3 ms on a 40 s, 5° multisine flight, measured against the truth stream), while its
    pitch rate Q̂ does not (0.04 ms; α̂ 0.13 ms ahead, the servo positions and the
    accelerometer are samples of the instant). The analysis is offline, so Q̇ is taken from
    Q̂ by the centred difference (zero phase) and nothing is shifted:
    every per-frame signal is used at its own frame. The block average then gives, by
    construction, the mean over the block's 5 frame intervals of every signal, and for Q̇
    the secant (Q̂(t_b+T) − Q̂(t_b))/T, T = 5 frames, of the same interval (the centred
    differences telescope): the measured C_M and its regressors are averages over one and
    the same interval, whatever the excitation spectrum. (The flight computer's twin, which
    runs online, lines its samples up by ``TWIN_ALIGN_FRAMES`` instead.)"""
    vehicle = vehicle if vehicle is not None else nominal()
    est = Estimator()
    chord = vehicle.geometry.mean_chord
    rows = []  # per trusted frame
    saturated = 0
    for i, frame in enumerate(frames):
        if progress is not None and i % 250 == 0:  # (hil.progress.SimTimeBar.at: log time)
            progress(frame.t_us * 1e-6)
        e = est.update(frame)
        if e.flags & UNTRUSTED:
            continue
        if biases is not None:
            biases.add(est, e)
        if frame.actuators is not None and frame.actuators.saturation:
            saturated = frame.t_us
        force = e.specific_force_b
        if frame.imu is not None and np.all(np.isfinite(frame.imu.specific_force_b)):
            force = np.asarray(frame.imu.specific_force_b, float) - e.accel_bias_b
        rows.append((e.t_us * 1e-6, e.alpha, e.elevator, e.q, e.V, e.h, e.phi,
                     float(force[0]), float(force[1]), float(force[2]),
                     saturated == frame.t_us, frame.nav is not None))
    if len(rows) < MIN_FRAMES:
        raise AnalysisInputError(f"only {len(rows)} trusted frames in the log: at least "
                                 f"{MIN_FRAMES} are needed ({len(frames) - len(rows)} of the "
                                 f"{len(frames)} decoded frames not trusted by the estimator "
                                 f"or not rebuilt)")
    a = np.array(rows)
    t, alpha, de, q, v, h, phi, fx, fy, fz, sat, nav = a.T
    # one zero-phase low-pass for every signal, measured coefficient and regressor alike
    # (LOWPASS_HZ), so that the model's linear relation holds between the filtered signals
    b, a_ = signal.butter(4, LOWPASS_HZ, fs=1.0 / float(np.median(np.diff(t))))
    alpha, de, q, v, h, phi, fx, fz = (signal.filtfilt(b, a_, x)
                                       for x in (alpha, de, q, v, h, phi, fx, fz))
    # Q̇, rad/s²: the centred difference of the (filtered) estimated pitch rate, zero phase
    # (one-sided at the two ends, which lie before the first block)
    qdot = np.gradient(q, t)
    loads = reconstruct(alpha, h, v, qdot, np.column_stack([fx, fy, fz]), phi, vehicle)
    cl, cd, cm, qbar = (np.asarray(x, float) for x in (loads.cl, loads.cd, loads.cm, loads.qbar))
    finite = np.isfinite(cl) & np.isfinite(cd) & np.isfinite(cm)
    if not finite.all():
        t, alpha, de, q, v, h, qbar, cl, cd, cm, sat, nav, qdot = (
            x[finite] for x in (t, alpha, de, q, v, h, qbar, cl, cd, cm, sat, nav, qdot))
    # every delayed δe must exist: the declared delay plus the largest searched, in frames
    frame_s = float(np.median(np.diff(t)))
    start = int(math.ceil((elevator_delay_s + effects.MAX_DELAY_S) / frame_s)) + 2
    # blocks placed on the navigation updates: the update is frame NAV_POSITION of a block
    navs = np.flatnonzero(nav[start + NAV_POSITION:] > 0)
    if len(navs):
        start += int(navs[0])

    # modal coordinate η1 through the published mode, driven by the α and Q̇ of each frame
    eta1 = effects.modal_coordinate(t, alpha, qdot, vehicle)
    n_frames = len(t) - start
    nb = n_frames // TWIN_AVERAGE_FRAMES
    n_use = nb * TWIN_AVERAGE_FRAMES

    def avg(x):  # the blocks' means, x per trusted frame
        return x[start:start + n_use].reshape(nb, TWIN_AVERAGE_FRAMES).mean(axis=1)

    data = {
        "t": avg(t),
        "alpha": avg(alpha),
        "CL": avg(cl), "CD": avg(cd), "CM": avg(cm),
        "qhat": avg(q * chord / (2 * v)),
        "mach": avg(v / atmosphere.speed_of_sound(h, vehicle.atmosphere)),
        "qbar": avg(qbar),
        "eta1_hat": avg(eta1),
        "mass": vehicle.mass.mass, "area": vehicle.geometry.reference_area,
    }
    dt = np.diff(data["t"])
    data["fs"] = 1.0 / float(np.median(dt))
    v_avg = avg(v)
    data["alphadot_hat"] = np.gradient(data["alpha"], data["t"]) * chord / (2 * v_avg)
    # keep: after the start-up, and blocks in which no actuator limit was hit
    inside = (data["t"] >= skip_s) & (data["t"] <= end_s)
    keep = inside & (avg(sat) == 0)
    if keep.sum() < MIN_SAMPLES:
        span = f"after {skip_s:g} s" if math.isinf(end_s) else f"in {skip_s:g}…{end_s:g} s"
        raise AnalysisInputError(f"only {int(keep.sum())} usable samples {span} "
                                 f"without actuator saturation: at least {MIN_SAMPLES} needed")
    data["saturated_samples"] = int((inside & ~keep).sum())
    for key, value in list(data.items()):
        if isinstance(value, np.ndarray) and value.shape == keep.shape:
            data[key] = value[keep]
    # δe(t − τ0 − τ) for any τ, block averaged over the kept blocks (the delay candidate)
    delayed = DelayedElevator(t, de, t[start:start + n_use], keep, elevator_delay_s)
    data["elevator_delayed"] = delayed
    data["elevator_rate_delayed"] = delayed.rates
    return data


class DelayedElevator:
    """δe(t − τ0 − m·FRAME_S) block-averaged over the kept blocks, for any real m ≥ 0
    (``delayed[m]``; ``delayed.rates[m]``: δė there, rad/s): the measured servo positions
    of every frame interpolated by a cubic spline (C², so the residual is a smooth function
    of the delay and its curvature gives σ, issue 14.2; the servo is a first-order lag, its
    position smooth on the 4 ms frames). ``t_frames``, ``de_frames``: s, rad of every
    trusted frame; ``t_used``: the frames of the blocks, in order; ``keep``: the blocks
    kept; ``base_s``: a declared delay τ0."""

    def __init__(self, t_frames, de_frames, t_used, keep, base_s: float = 0.0):
        from scipy.interpolate import CubicSpline

        self._spline = CubicSpline(np.asarray(t_frames, float), np.asarray(de_frames, float))
        self._rate = self._spline.derivative()
        self._t = np.asarray(t_used, float)
        self._keep = np.asarray(keep, bool)
        self._base = float(base_s)
        self._cache: dict[tuple[str, float], np.ndarray] = {}
        self.rates = _Rates(self)

    def _blocks(self, which: str, m: float) -> np.ndarray:
        key = (which, float(m))
        out = self._cache.get(key)
        if out is None:
            f = self._spline if which == "de" else self._rate
            x = f(self._t - self._base - float(m) * effects.FRAME_S)
            out = x.reshape(-1, TWIN_AVERAGE_FRAMES).mean(axis=1)[self._keep]
            if len(self._cache) > 256:
                self._cache.clear()
            self._cache[key] = out
        return out

    def __getitem__(self, m: float) -> np.ndarray:
        return self._blocks("de", m)

    def subset(self, keep: np.ndarray) -> DelayedElevator:
        """The same δe for the kept blocks ``keep`` (boolean over the blocks kept here): a
        segment of the log (:func:`subset`)."""
        new = copy.copy(self)
        mask = self._keep.copy()
        mask[np.flatnonzero(mask)[~np.asarray(keep, bool)]] = False
        new._keep = mask
        new._cache = {}
        new.rates = _Rates(new)
        return new


class _Rates:
    def __init__(self, owner: DelayedElevator):
        self._owner = owner

    def __getitem__(self, m: float) -> np.ndarray:
        return self._owner._blocks("rate", m)


def heldout_mask(t: np.ndarray) -> np.ndarray:
    """True for training samples: every ``HELDOUT_EVERY``-th block of 1 s is held out."""
    block = np.floor((t - t[0]) / HELDOUT_BLOCK_S).astype(int)
    return (block % HELDOUT_EVERY) != HELDOUT_EVERY - 1


# ------------------------------------------------------------------------------ analysis


def parse_window(text: str) -> tuple[float, float]:
    """``START:END`` (s of log time, either side may be empty) → (start, end); the start is
    never earlier than :data:`SKIP_S`. Raises ValueError with a message."""
    parts = text.split(":")
    if len(parts) != 2:
        raise ValueError(f"--window must be START:END in seconds (e.g. 3:9.9), got {text!r}")
    try:
        start = float(parts[0]) if parts[0].strip() else SKIP_S
        end = float(parts[1]) if parts[1].strip() else math.inf
    except ValueError:
        raise ValueError(f"--window must be START:END in seconds, got {text!r}") from None
    if math.isnan(start) or math.isnan(end) or start < 0 or end <= start:
        raise ValueError(f"--window needs 0 <= START < END, got {text!r}")
    return max(start, SKIP_S), end


def analyze(path, structure: ModelStructure | None = None, threshold=effects.F_THRESHOLD,
            window: tuple[float, float] | None = None, segment: bool = True,
            quiet: bool = True):
    """Everything ``hfv analyze`` reports: (report dict, per-channel results, data,
    augmented structure) of the whole window.
    ``window`` (start, end) in s of log time restricts the analysed samples (default: from
    :data:`SKIP_S` to the end), e.g. to one side of a fault.

    The window is searched for changes of the declared model's coefficients
    (:mod:`ground.analysis.segments`; ``change_points``, and ``largest_change`` the best
    break whether reported or not). With a change and ``segment``, each segment between the
    changes is analysed on its own as well (``segments``: its window, fit and report, the
    same keys as the whole log's), and a note says that the whole-log fit mixes two sets of
    coefficients. Not ``quiet`` (``hfv analyze``), progress bars on a terminal: the log time
    estimated, then the fits done."""
    structure = structure if structure is not None else ModelStructure.published()
    start_s, end_s = window if window is not None else (SKIP_S, math.inf)
    unsupported = set(structure.signals()) - {"qhat", "mach", "qbar"}
    if unsupported:
        raise AnalysisInputError(f"the declared model needs signal(s) {sorted(unsupported)} "
                                 "that the analysis cannot rebuild from measured data")
    frames, bad, counts = read_frames(path)
    refused = counts.pop("refused")
    failures = counts.pop("decode_failures")
    inferred = counts.pop("saturation_inferred")
    biases = sensor_bias.BiasTracker()
    log_s = frames[-1].t_us * 1e-6 if frames else 0.0
    try:
        with SimTimeBar(log_s, "hfv analyze: estimating", quiet=quiet) as bar:
            data = prepare(frames, biases=biases, skip_s=start_s, end_s=end_s,
                           elevator_delay_s=structure.elevator_delay_s,
                           progress=bar.at if bar.shown else None)
            bar.at(log_s)
    except AnalysisInputError as exc:
        if not failures:
            raise
        raise AnalysisInputError(f"{path}: {exc}; {decode_failure_text(failures, len(frames))}"
                                 ) from exc
    report = {"log": str(path), "samples": int(len(data["t"])), "frames": len(frames),
              "window_s": [start_s, end_s if math.isfinite(end_s) else None],
              "bad_frames": bad, "decode_failures": failures,
              "saturation_inferred_frames": inferred,
              "messages": counts, "log_records_refused": refused,
              "declared_model": structure.to_dict()}
    fits = StepsBar(2, "hfv analyze: fitting", "fits", quiet=quiet)
    fit, results, augmented = analyze_samples(data, structure, threshold, biases,
                                              (start_s, end_s))
    fits.advance()
    report.update(fit)
    declared = {c: tuple(t.name for t in structure.terms(c)) for c in CHANNELS}
    changes, largest = segments.detect_changes(declared, data)
    fits.advance()  # the change search
    report["change_points"] = [c.as_dict() for c in changes]
    report["largest_change"] = largest
    if changes and segment:
        report["segments"] = []
        parts = segments.segments(changes, start_s, end_s)
        fits.grow(len(parts))
        for a, b in parts:
            part = {"window_s": [a, b if math.isfinite(b) else None]}
            inside = (data["t"] >= a) & (data["t"] <= b)
            if inside.sum() < MIN_SAMPLES:
                part["skipped"] = (f"{int(inside.sum())} samples: at least {MIN_SAMPLES} "
                                   "are needed")
            else:
                sub = subset(data, inside)
                part["samples"] = int(len(sub["t"]))
                part.update(analyze_samples(sub, structure, threshold, biases, (a, b))[0])
            report["segments"].append(part)
            fits.advance()
        when = ", ".join(f"{c.t_s:.2f} s (F {c.statistic:.0f})" for c in changes)
        report["model_notes"] = [
            f"the coefficients change at {when}: the whole-log fit mixes the coefficients "
            f"of {len(changes) + 1} segments and its added terms may stand for the change; "
            "each segment is analysed on its own (segments)", *report["model_notes"]]
    fits.close()
    return report, results, data, augmented


def subset(data: dict, keep: np.ndarray) -> dict:
    """The samples ``keep`` (boolean, over the samples) of a :func:`prepare` result."""
    out = {}
    for key, value in data.items():
        if isinstance(value, np.ndarray) and value.shape == keep.shape:
            out[key] = value[keep]
        elif isinstance(value, dict):
            out[key] = {m: x[keep] for m, x in value.items()}
        elif isinstance(value, DelayedElevator):
            out[key] = value.subset(keep)
        else:
            out[key] = value
    if isinstance(out.get("elevator_delayed"), DelayedElevator):
        out["elevator_rate_delayed"] = out["elevator_delayed"].rates
    return out


def analyze_samples(data: dict, structure: ModelStructure, threshold: float,
                    biases: sensor_bias.BiasTracker, window: tuple[float, float]):
    """(report entries ``samples``… ``model_notes``, per-channel results, augmented structure)
    of the prepared samples ``data`` (the whole window or one segment of it); ``window`` (s)
    selects the bias states tested."""
    train = heldout_mask(data["t"])
    declared = {c: tuple(t.name for t in structure.terms(c)) for c in CHANNELS}
    results = effects.select_channels(declared, data, train, threshold)
    screening = effects.first_screening(declared, data, train)
    report = {"channels": {}, "sensors": {}}
    near = effects.near_alternatives(results, data, train)
    for c, res in results.items():
        aero = [a for a in res.added if effects.BY_NAME[a.effect].kind != "bias"]
        sensor = [a for a in res.added if effects.BY_NAME[a.effect].kind == "bias"]
        entry = {"added": [a.as_dict() for a in aero], **res.summary,
                 "refused": res.refused,
                 "screening": screening[c],
                 "spectral_peak_before": effects.spectral_peak(res.residual_before[train],
                                                               data["fs"]),
                 "spectral_peak_after": effects.spectral_peak(res.residual_after[train],
                                                              data["fs"]),
                 "declared_coefficients": dict(zip(
                     [t.coefficient_name(c) for t in structure.terms(c)],
                     res.theta_before.tolist(), strict=False))}
        if sensor:
            entry["sensor_effects"] = [a.effect for a in sensor]
        entry["near_alternatives"] = near.get(c, [])
        report["channels"][c] = entry
        for a in sensor:
            name = effects.BY_NAME[a.effect].sensor
            s = report["sensors"].setdefault(name, {"added": []})
            s["added"].append({**a.as_dict(), "channel": c,
                               "unit": effects.BY_NAME[a.effect].unit})
    # constant sensor biases: from the estimator's bias states (ground/analysis/sensor_bias.py)
    found, tested = biases.effects(window[0], threshold, window[1])
    for name, s in found.items():
        report["sensors"].setdefault(name, {"added": []})["added"].extend(s["added"])
    report["sensor_bias_tests"] = tested
    augmented, notes = effects.augmented_structure(structure, results, tuple(SUPPLIED_SIGNALS))
    report["augmented_model"] = augmented.to_dict()
    report["model_notes"] = notes
    return report, results, augmented


def print_report(report: dict, out=sys.stdout) -> None:
    p = lambda *a: print(*a, file=out)  # noqa: E731
    p(f"hfv analyze: {report['log']}")
    p(f"  {report['frames']} frames, {report['samples']} samples at 50 Hz "
      f"({report['bad_frames']} frames failed to decode)")
    for why, n in report.get("decode_failures", {}).items():
        p(f"    {n} × {why}")
    if report.get("saturation_inferred_frames"):
        p(f"  saturation mask absent: inferred from the positions on "
          f"{report['saturation_inferred_frames']} frames")
    start, end = report["window_s"]
    p(f"  analysed: {start:g} s to {'the end' if end is None else f'{end:g} s'} of log time")
    _print_fit(report, p)
    for note in report["model_notes"]:
        p(f"note: {note}")
    largest = report.get("largest_change")
    if largest is not None:
        found = report.get("change_points") or []
        what = ("; ".join(f"{c['t_s']:.2f} s (F {c['statistic']:.0f}: " + ", ".join(
            f"{k} {v:.0f}" for k, v in c["channel_statistic"].items()) + ")" for c in found)
            if found else f"none (largest F {largest['statistic']:.1f} at "
                          f"{largest['t_s']:.2f} s)")
        p(f"\nchanges of the coefficients (Σ_c F of a step in every declared coefficient, "
          f"threshold {segments.CHANGE_THRESHOLD:g}): {what}")
    for k, part in enumerate(report.get("segments", [])):
        a, b = part["window_s"]
        span = f"{a:g} s to {'the end' if b is None else f'{b:g} s'}"
        if "skipped" in part:
            p(f"\n=== segment {k + 1}: {span}: not analysed ({part['skipped']})")
            continue
        p(f"\n=== segment {k + 1}: {span}, {part['samples']} samples")
        _print_fit(part, p)
        for note in part["model_notes"]:
            p(f"note: {note}")


def _print_fit(report: dict, p) -> None:
    """The channels and sensors of one fit (the whole log's or a segment's)."""
    for c, e in report["channels"].items():
        p(f"\n{c}: residual RMS {e['residual_rms_before']:.3e} -> {e['residual_rms_after']:.3e}"
          f", held out {e['heldout_rms_before']:.3e} -> {e['heldout_rms_after']:.3e}")
        p(f"    R² {e['r2_before']:.6f} -> {e['r2_after']:.6f}; Ljung–Box p "
          f"{e['whiteness_p_before']:.2g} -> {e['whiteness_p_after']:.2g}")
        sb, sa = e["spectral_peak_before"], e["spectral_peak_after"]
        p(f"    spectrum: largest peak {sb['frequency_hz']:.2f} Hz ({sb['ratio']:.0f}× the "
          f"band median) -> {sa['frequency_hz']:.2f} Hz ({sa['ratio']:.0f}×)")
        top = ", ".join(f"{r['effect']} {r['statistic']:.1f}" for r in e["screening"][:5])
        p(f"    screening against the declared model (F): {top}")
        for a in e["added"]:
            extra = (f" at {a['frequency_hz']:.3f} Hz" if "frequency_hz" in a else "")
            p(f"  + {a['effect']}{extra}: {a['coefficient']:.4g} ± {a['sigma']:.2g} "
              f"(partial F {a['statistic']:.1f} > {a['threshold']:g})")
        for s in e.get("sensor_effects", []):
            p(f"  + sensor effect {s} (see sensors)")
        for n in e.get("near_alternatives", []):
            r = n["runner_up"]
            p(f"  ~ {n['effect']} or {r['effect']}: nearly interchangeable here (correlation "
              f"{n['correlation']:.3f} given the rest of the model; the runner-up has "
              f"{n['f_ratio']:.0%} of its F): {n['effect']} {n['coefficient']:.4g} ± "
              f"{n['sigma']:.2g} (F {n['statistic']:.1f}) vs {r['effect']} "
              f"{r['coefficient']:.4g} ± {r['sigma']:.2g} (F {r['statistic']:.1f})")
        r = e.get("refused")
        if r:
            p(f"  stop: best remaining {r['effect']} F = {r['statistic']:.1f} "
              f"(threshold {r['threshold']:g}): {r['reason']}")
        if not e["added"] and not e.get("sensor_effects"):
            p("  nothing added: the declared model explains the data")
    for name, s in report["sensors"].items():
        for a in s["added"]:
            p(f"\nsensor {name}: {a['effect']} = {a['coefficient']:.4g} ± {a['sigma']:.2g} "
              f"{a['unit']} (in {a['channel']}, F {a['statistic']:.1f})")


def plot(results, data, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    files = []
    t = data["t"]
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for ax, (c, r) in zip(axes, results.items(), strict=True):
        ax.plot(t, r.residual_before, lw=0.6, label="declared model")
        ax.plot(t, r.residual_after, lw=0.6, label="augmented model")
        ax.set_ylabel(f"{c} residual")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    files.append(out / "residuals.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for ax, (c, r) in zip(axes, results.items(), strict=True):
        for res, label in ((r.residual_before, "declared"), (r.residual_after, "augmented")):
            f, pxx = effects.spectrum(res, data["fs"])
            ax.semilogy(f, pxx, lw=0.8, label=label)
        ax.set_ylabel(f"{c} PSD")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("f (Hz)")
    files.append(out / "spectrum.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for ax, (c, r) in zip(axes, results.items(), strict=True):
        ax.plot(t, data[c], lw=0.6, color="k", label="measured")
        ax.plot(t, data[c] - r.residual_before, lw=0.8, label="declared fit")
        ax.plot(t, data[c] - r.residual_after, lw=0.8, label="augmented fit")
        ax.set_ylabel(c)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    files.append(out / "fit.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    return files


def _clean(obj):
    """JSON-safe: NaN/inf → None, numpy scalars → float."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hfv analyze", description="From a tlog's residuals to "
                                "the effects the declared model lacks: each channel's model is "
                                "fitted, candidate terms and an elevator delay are screened, "
                                "and the augmented model is reported.")
    p.add_argument("log", help="tlog (docs/protocol.md §11) with the measured data")
    p.add_argument("--model", default=None, metavar="FILE|NAME",
                   help="declared model structure: a file (TOML/JSON) or a packaged model's "
                        "name (default: the published structure)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="folder for figures and analysis.json")
    p.add_argument("--write-model", type=writable_file("--write-model"), default=None,
                   metavar="FILE",
                   help="write the augmented model structure (for --twin-model)")
    p.add_argument("--threshold", type=finite_number("--threshold", positive=True),
                   default=effects.F_THRESHOLD,
                   help=f"partial-F threshold (default {effects.F_THRESHOLD:g})")
    p.add_argument("--window", default=None, metavar="START:END",
                   help=f"analyse only this part of the log, s of log time (default "
                        f"{SKIP_S:g}: to the end; e.g. 3:9.9 for the part before a fault at "
                        f"10 s)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bars (they are drawn on stderr only on a terminal)")
    p.add_argument("--no-segments", action="store_true",
                   help="do not analyse the segments between changes of the coefficients "
                        "(the changes are still searched and reported)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.out:
            check_new_folder("--out", args.out)
        structure = ModelStructure.load(args.model) if args.model else None
        window = parse_window(args.window) if args.window is not None else None
        report, results, data, augmented = analyze(args.log, structure, args.threshold, window,
                                                     segment=not args.no_segments,
                                                     quiet=args.quiet)
    except (AnalysisInputError, ValueError, OSError) as exc:
        print(f"hfv analyze: {exc}", file=sys.stderr)
        return 2
    report = _clean(report)
    if args.out:
        out = Path(args.out)
        report["figures"] = [str(f) for f in plot(results, data, out)]
        (out / "analysis.json").write_text(json.dumps(report, indent=2))
    if args.write_model:
        augmented.save(args.write_model)
        report["model_file"] = args.write_model
    if args.json:
        print(json.dumps(report))
    else:
        print_report(report)
        if args.write_model:
            print(f"augmented model written to {args.write_model}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
