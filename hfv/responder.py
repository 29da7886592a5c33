"""A minimal flight computer for tests, demos and benchmarks: not the paper's method.

It flies the open-loop-unstable vehicle by linear state feedback about the initial trim
(tracking the scenario's altitude and speed references),
designed by LQR on the published model's rigid Jacobians (h, V, α, θ, Q) and fed only by
the sensors: h, V, θ, Q from the navigation solution and the gyro, α = θ − γ with
γ = atan2(−v_down, v_north). It answers every sensor frame with one actuator command, as the
lockstep contract asks. The real flight computer (digital twin + MPSP) is ``onboard``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import linalg

from hil import dynamics, trim
from hil.measurements import ActuatorCommand, SensorFrame
from hil.mission import Mission, reference_commands
from hil.parameters import VehicleParameters, nominal
from hil.state import S, U

RIGID = [S.H, S.V, S.ALPHA, S.THETA, S.Q]
#: LQR weights (design choice): 1/(acceptable deviation)² per state and input.
STATE_WEIGHTS = np.array([1 / 50.0**2, 1 / 5.0**2, 1 / math.radians(0.5) ** 2,
                          1 / math.radians(0.5) ** 2, 1 / math.radians(1.0) ** 2])
INPUT_WEIGHTS = np.array([1 / 0.05**2, 1 / math.radians(2.0) ** 2])


class TrimHoldController:
    """u = u_trim − K (x − x_trim) with K from the continuous-time LQR; limits applied."""

    def __init__(self, scenario: Mission, vehicle: VehicleParameters | None = None):
        """``scenario``: a :class:`hil.mission.Mission` or anything with its fields."""
        vehicle = vehicle if vehicle is not None else nominal()
        self.scenario = scenario
        h0, v0 = scenario.initial.altitude_ft, scenario.initial.speed_fps
        result = trim.trim(h0, v0, vehicle)
        if not result.success:
            raise ValueError(f"responder: no trim at {h0} ft, {v0} ft/s")
        a, b = dynamics.jacobians(result.state, result.inputs, vehicle)
        a, b = a[np.ix_(RIGID, RIGID)], b[RIGID, :]
        p = linalg.solve_continuous_are(a, b, np.diag(STATE_WEIGHTS), np.diag(INPUT_WEIGHTS))
        self.gain = np.linalg.solve(np.diag(INPUT_WEIGHTS), b.T @ p)  # (2, 5)
        self.x_trim = result.state[RIGID]
        self.u_trim = result.inputs.copy()
        self._nav: np.ndarray | None = None  # [h, V, α, θ] from the last navigation sample
        self._q = 0.0

    def command(self, frame: SensorFrame) -> ActuatorCommand:
        """The answer to one sensor frame (holds trim until a navigation sample arrives)."""
        if frame.imu is not None and math.isfinite(frame.imu.rate_b[1]):
            self._q = float(frame.imu.rate_b[1])
        if frame.nav is not None:
            v_n, _, v_d = frame.nav.velocity_ned
            gamma = math.atan2(-v_d, v_n)
            speed = math.hypot(v_n, v_d)
            h = -frame.nav.position_ned[2]
            values = np.array([h, speed, frame.nav.pitch - gamma, frame.nav.pitch])
            if np.all(np.isfinite(values)):
                self._nav = values
        if self._nav is None:
            u = self.u_trim.copy()
        else:
            x = np.append(self._nav, self._q)
            # track the scenario's reference: h_ref, V_ref, and θ = α_trim + γ_ref
            ref = reference_commands(self.scenario, frame.t_us * 1e-6)
            gamma_ref = math.asin(max(-1.0, min(1.0, ref.altitude_rate_fps / ref.speed_fps)))
            x_ref = self.x_trim.copy()
            x_ref[0], x_ref[1] = ref.altitude_ft, ref.speed_fps
            x_ref[3] = self.x_trim[2] + gamma_ref
            u = self.u_trim - self.gain @ (x - x_ref)
        phi = min(max(u[U.PHI], 0.0), 1.2)
        de = min(max(u[U.ELEVATOR], -math.radians(30.0)), math.radians(30.0))
        return ActuatorCommand(t_us=frame.t_us, phi=phi, elevator=de, lockstep=True)


# --------------------------------------------------------------------------- UDP shell


def serve(controller, endpoint, stop=lambda: False, idle_timeout_s: float = 5.0,
          answer=True) -> dict:
    """Answer every sensor frame that arrives on ``endpoint`` with one actuator command.

    A frame is the messages up to and including its HIL_SENSOR (docs/protocol.md). Returns
    counts when no frame has arrived for ``idle_timeout_s`` after the first, or on ``stop()``.
    Bad frames are counted and answered with nothing (the plant then counts a missing answer).
    """
    import time

    from hil import wire

    counts = {"frames": 0, "answers": 0, "bad_frames": 0}
    pending: list = []
    last_frame = None
    heartbeat_due = 0.0
    while not stop():
        now = time.monotonic()
        if now >= heartbeat_due:
            endpoint.send(wire.encode_heartbeat(wire.ONBOARD))
            heartbeat_due = now + 1.0
        if last_frame is not None and now - last_frame > idle_timeout_s:
            break
        for msg in endpoint.poll(0.2):
            kind = msg.get_type()
            if kind not in ("HIL_SENSOR", "ODOMETRY", "ACTUATOR_OUTPUT_STATUS"):
                continue
            pending.append(msg)
            if kind != "HIL_SENSOR":
                continue
            counts["frames"] += 1
            last_frame = time.monotonic()
            try:
                frame = wire.decode_sensor_frame(pending)
            except wire.WireError:
                counts["bad_frames"] += 1
                pending = []
                continue
            pending = []
            if answer:
                endpoint.send(wire.encode_actuator_command(controller.command(frame)))
                counts["answers"] += 1
    return counts


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json
    import signal
    import sys

    from hil import wire
    from hil.link import MavEndpoint
    from hil.scenario import ScenarioError, load_scenario

    parser = argparse.ArgumentParser(prog="python -m hfv.responder",
                                     description="minimal lockstep flight computer (LQR)")
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--plant", default=f"{wire.DEFAULT_HOST}:{wire.HIL_PORT}",
                        help="HOST:PORT of the plant's HIL link")
    parser.add_argument("--bind", default=f"{wire.DEFAULT_HOST}:0", help="local HOST:PORT")
    parser.add_argument("--idle-timeout", type=float, default=5.0)
    args = parser.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
        host, _, port = args.plant.rpartition(":")
        bhost, _, bport = args.bind.rpartition(":")
        plant_address, bind = (host, int(port)), (bhost, int(bport))
    except (ScenarioError, ValueError) as exc:
        print(f"responder: {exc}", file=sys.stderr)
        return 2
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    signal.signal(signal.SIGINT, lambda *_: stopping.append(1))
    controller = TrimHoldController(scenario)
    with MavEndpoint(wire.ONBOARD, bind=bind, remote=plant_address,
                     link_id=wire.HIL_LINK_ID) as endpoint:
        counts = serve(controller, endpoint, stop=lambda: bool(stopping),
                       idle_timeout_s=args.idle_timeout)
        counts["link"] = dataclasses.asdict(endpoint.counters)
    print(json.dumps(counts), file=sys.stderr)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
