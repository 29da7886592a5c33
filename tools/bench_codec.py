"""Benchmark of the MAVLink path of one lockstep frame: the fast codec against pymavlink's own.

A benchmark, not a test: it measures and prints figures, it asserts nothing about speed.

The plant flies the scenario in-process with the minimal responder's controller (not timed)
and its sensor frames and answers are recorded. Then, for every recorded frame, the four
steps that ``hfv sim`` and the UDP processes do on each 4 ms frame are timed with
``time.perf_counter``:

1. plant, sensor frame: ``wire.encode_sensor_frame`` + ``MavCodec(wire.PLANT).pack`` of
   each message (HIL_SENSOR every frame, ACTUATOR_OUTPUT_STATUS, ODOMETRY at 50 Hz);
2. flight computer: ``MavCodec(wire.ONBOARD).unpack`` of the datagram +
   ``wire.decode_sensor_frame``;
3. flight computer, answer: ``wire.encode_actuator_command`` + pack;
4. plant: unpack of the answer + ``wire.decode_actuator_command``.

"old" is ``MavCodec(..., reference=True)`` (pymavlink's ``MAVLink.send`` and
``MAVLink.decode`` for every packet) with the wire schema's reference encoders and decoders
(``wire.REFERENCE``); "new" is the default ``MavCodec`` with the wire schema's fast forms.
The two are timed alternately, pass after pass, in the same process, and every datagram of
the two paths is compared byte for byte (a mismatch stops the benchmark). Figures: median and
99th percentile in µs per frame, with the load average before and after.

    python tools/bench_codec.py                 # readable table
    python tools/bench_codec.py --json          # one JSON object on stdout
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from hfv.responder import TrimHoldController  # noqa: E402
from hil import wire  # noqa: E402
from hil.link import MavCodec, SequenceRegistry  # noqa: E402
from hil.plant import Plant  # noqa: E402
from hil.scenario import ScenarioError, load_scenario  # noqa: E402

STEPS = ("sensor encode+pack", "sensor unpack+decode", "answer encode+pack",
         "answer unpack+decode")


def record_frames(scenario, duration_s: float) -> tuple[list, list]:
    """The sensor frames and the answers of ``duration_s`` of closed-loop flight."""
    scenario = dataclasses.replace(scenario, duration_s=duration_s)
    plant = Plant(scenario)
    controller = TrimHoldController(scenario)
    frames, answers = [], []
    while not plant.finished:
        frame = plant.sense()
        command = controller.command(frame)
        frames.append(frame)
        answers.append(command)
        plant.step(command)
    return frames, answers


class CodecPath:
    """One codec path: the plant's and the flight computer's codec and the wire functions."""

    def __init__(self, reference: bool):
        sequences = SequenceRegistry()  # its own counters: both paths start at 0
        self.plant = MavCodec(wire.PLANT, reference=reference, sequences=sequences)
        self.onboard = MavCodec(wire.ONBOARD, reference=reference, sequences=sequences)
        self.schema = wire.REFERENCE if reference else wire

    def frame(self, frame, command, out: np.ndarray) -> tuple[bytes, bytes]:
        """Time the four steps of one frame into ``out`` (µs); return the two datagrams."""
        schema, plant, onboard = self.schema, self.plant, self.onboard
        t0 = time.perf_counter()
        datagram = b"".join([plant.pack(m) for m in schema.encode_sensor_frame(frame)])
        t1 = time.perf_counter()
        schema.decode_sensor_frame(onboard.unpack(datagram))
        t2 = time.perf_counter()
        answer = onboard.pack(schema.encode_actuator_command(command))
        t3 = time.perf_counter()
        schema.decode_actuator_command(plant.unpack(answer)[0])
        t4 = time.perf_counter()
        out[0], out[1], out[2], out[3] = t1 - t0, t2 - t1, t3 - t2, t4 - t3
        out *= 1e6
        return datagram, answer


def bench(frames: list, answers: list, passes: int) -> dict:
    """Time old and new alternately over every recorded frame, ``passes`` times."""
    n = len(frames)
    timings = {name: np.empty((passes, n, len(STEPS))) for name in ("old", "new")}
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for p in range(passes):
            # fresh codecs each pass: both start at sequence number 0 and must agree
            old, new = CodecPath(reference=True), CodecPath(reference=False)
            for i, (frame, command) in enumerate(zip(frames, answers, strict=True)):
                order = (("old", old), ("new", new)) if (i + p) % 2 == 0 else (
                    ("new", new), ("old", old))
                datagrams = {}
                for name, path in order:
                    datagrams[name] = path.frame(frame, command, timings[name][p, i])
                if datagrams["old"] != datagrams["new"]:
                    raise SystemExit(f"bench_codec: frame {i}: old and new datagrams differ")
    finally:
        if gc_was_enabled:
            gc.enable()
    result = {}
    for name, t in timings.items():
        per_step = t.reshape(-1, len(STEPS))
        result[name] = {step: _stats(per_step[:, k]) for k, step in enumerate(STEPS)}
        result[name]["frame total"] = _stats(per_step.sum(axis=1))
    return result


def _stats(samples: np.ndarray) -> dict:
    p50, p99 = np.percentile(samples, [50, 99])
    return {"median_us": float(p50), "p99_us": float(p99), "mean_us": float(samples.mean())}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python tools/bench_codec.py",
                                description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper", help="scenario name or TOML path")
    p.add_argument("--duration", type=float, default=6.0,
                   help="simulated seconds of recorded frames (default 6: 1500 frames)")
    p.add_argument("--passes", type=int, default=3, help="timed passes (default 3)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = p.parse_args(argv)
    if not args.duration > 0 or args.passes < 1:
        raise SystemExit("bench_codec: --duration must be > 0 and --passes >= 1")
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise SystemExit(f"bench_codec: {exc}") from None
    frames, answers = record_frames(scenario, args.duration)
    load_before = os.getloadavg()
    result = bench(frames, answers, args.passes)
    report = {"scenario": args.scenario, "frames": len(frames), "passes": args.passes,
              "loadavg_before": load_before, "loadavg_after": os.getloadavg(),
              "messages_per_frame_mean": float(np.mean(
                  [len(wire.encode_sensor_frame(f)) for f in frames])),
              **result}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"MAVLink path per 4 ms frame, {report['frames']} frames x {args.passes} passes, "
          f"{report['messages_per_frame_mean']:.2f} sensor messages a frame "
          f"(load average {' '.join(f'{x:.2f}' for x in load_before)} before, "
          f"{' '.join(f'{x:.2f}' for x in report['loadavg_after'])} after)")
    print(f"{'µs per frame':26s} {'old p50':>9s} {'old p99':>9s} {'new p50':>9s} "
          f"{'new p99':>9s} {'p50 ×':>7s}")
    for step in (*STEPS, "frame total"):
        o, n = result["old"][step], result["new"][step]
        print(f"{step:26s} {o['median_us']:9.1f} {o['p99_us']:9.1f} {n['median_us']:9.1f} "
              f"{n['p99_us']:9.1f} {o['median_us'] / n['median_us']:7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
