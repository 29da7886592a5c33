"""Faults the plant can apply: airframe damage, elevator faults, sensor faults.

Plant truth only: the flight computer never imports this module. The vocabulary is the
scenario file's (unit, type) pairs; :mod:`hil.wire` maps MAV_CMD_INJECT_FAILURE onto it
(docs/protocol.md, "Fault mapping").

* airframe / damage, severity = factor (0.6 is Table 1): all 12 aero coefficients × factor.
* elevator / loss_of_effectiveness, severity = ρ in [0, 1]: the aerodynamics sees ρ·δe while
  the servo (and its position sensor) reports δe: the surface is damaged, the servo works.
* elevator / stuck: the servo holds its present position.
* gyro, accel, air_data, navigation, actuator_position / off, stuck, garbage, wrong, slow,
  delayed, intermittent: at the sensor output; severity per type, see
  :class:`hil.sensors.SensorFault`.
* any unit / ok: clears that unit's fault.

A fault state is immutable: applying a fault returns a new :class:`FaultState`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from hil.sensors import SensorFault, SensorFaultType, SensorUnit

#: Sensor units and fault types by their scenario-file names (the enums' values).
SENSOR_UNITS = {unit.value: unit for unit in SensorUnit}
SENSOR_TYPES = {t.value: t for t in SensorFaultType if t is not SensorFaultType.OK}
#: Every (unit, type) pair the plant implements; "ok" clears any unit.
SUPPORTED = frozenset(
    {("airframe", "damage"), ("elevator", "loss_of_effectiveness"), ("elevator", "stuck")}
    | {(u, t) for u in SENSOR_UNITS for t in SENSOR_TYPES}
    | {(u, "ok") for u in ("airframe", "elevator", *SENSOR_UNITS)}
)


class UnsupportedFault(ValueError):
    """A (unit, type) pair the plant does not implement, or a bad severity."""


@dataclass(frozen=True)
class FaultState:
    """Faults in force. Defaults: a healthy vehicle."""

    aero_factor: float = 1.0  # airframe damage: every aero coefficient × this
    elevator_effectiveness: float = 1.0  # δe seen by the aerodynamics = this × δe servo
    elevator_stuck: bool = False
    sensors: Mapping[SensorUnit, SensorFault] = field(
        default_factory=lambda: MappingProxyType({}))

    @property
    def active(self) -> list[str]:
        """Human-readable list of the faults in force (for status and logs)."""
        out = []
        if self.aero_factor != 1.0:
            out.append(f"airframe damage ×{self.aero_factor:g}")
        if self.elevator_effectiveness != 1.0:
            out.append(f"elevator effectiveness {self.elevator_effectiveness:g}")
        if self.elevator_stuck:
            out.append("elevator stuck")
        for unit, fault in self.sensors.items():
            out.append(f"{unit.name.lower()} {fault.type.name.lower()}")
        return out

    def apply(self, unit: str, type_: str, severity: float = 0.0) -> FaultState:
        """The state after injecting (unit, type) with ``severity``; raises UnsupportedFault."""
        if (unit, type_) not in SUPPORTED:
            raise UnsupportedFault(f"fault {unit}/{type_} is not implemented by the plant")
        if not math.isfinite(severity):
            raise UnsupportedFault(f"fault {unit}/{type_}: severity must be finite")
        if unit == "airframe":
            if type_ == "ok":
                return dataclasses.replace(self, aero_factor=1.0)
            if not 0.0 < severity <= 2.0:
                raise UnsupportedFault(f"airframe damage factor must be in (0, 2], got {severity}")
            return dataclasses.replace(self, aero_factor=severity)
        if unit == "elevator":
            if type_ == "ok":
                return dataclasses.replace(self, elevator_effectiveness=1.0, elevator_stuck=False)
            if type_ == "stuck":
                return dataclasses.replace(self, elevator_stuck=True)
            if not 0.0 <= severity <= 1.0:
                raise UnsupportedFault(f"elevator effectiveness must be in [0, 1], got {severity}")
            return dataclasses.replace(self, elevator_effectiveness=severity)
        sensor = SENSOR_UNITS[unit]
        faults = dict(self.sensors)
        if type_ == "ok":
            faults.pop(sensor, None)
        else:
            faults[sensor] = SensorFault(SENSOR_TYPES[type_], severity)
        return dataclasses.replace(self, sensors=MappingProxyType(faults))
