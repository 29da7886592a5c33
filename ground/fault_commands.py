"""Fault names as people type them ↔ MAV_CMD_INJECT_FAILURE commands. No sockets.

The names are the plant's fault vocabulary (scenario files, ``hil/faults.py``): the last
column of docs/protocol.md's fault mapping. A fault is written **UNIT TYPE**, clears
included (``airframe ok``, ``gyro ok``)::

    airframe damage --severity 0.6          SYSTEM_SERVO/WRONG, factor on every coefficient
    elevator loss_of_effectiveness --severity 0.6   (alias: elevator loe)  SYSTEM_SERVO/SLOW
    elevator stuck                          SYSTEM_SERVO/STUCK
    airframe ok  |  elevator ok             SYSTEM_SERVO/OK: clears both (one wire command)
    gyro|accel|air_data|navigation  off|stuck|garbage|wrong|slow|delayed|intermittent|ok

Aliases: ``baro`` = ``air_data``, ``gps``/``nav`` = ``navigation``, ``loe`` =
``loss_of_effectiveness``; case and ``-``/``_`` do not matter.

Severities typed on the command line are in the wire's SI units (the table of
docs/protocol.md: rad/s, m/s², hPa, m, s, or dimensionless); scenario files give them in the
plant's internal units. :class:`hil.wire.FaultCommand` holds internal units either way, and
:func:`hil.wire.encode_fault_command` puts SI on the wire.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from hil import wire

UNIT_ALIASES = {"baro": "air_data", "airdata": "air_data", "gps": "navigation",
                "nav": "navigation", "accelerometer": "accel"}
TYPE_ALIASES = {"loe": "loss_of_effectiveness"}


class FaultArgumentError(ValueError):
    """A fault named or parametrised wrongly; the message says what would be right."""


def _named_specs() -> dict[tuple[str, str], wire.FaultSpec]:
    """(unit, type) in the plant's vocabulary → the wire contract's entry (instance 0)."""
    named = {}
    for spec in wire.FAULT_TABLE.values():
        if spec.instance != wire.FAULT_INSTANCE:
            continue
        for unit, kind in spec.plant_actions:
            named[(unit, kind)] = spec
    return named


#: Every fault a person can name, by (unit, type) of the plant's vocabulary.
NAMED_FAULTS: Mapping[tuple[str, str], wire.FaultSpec] = MappingProxyType(_named_specs())
UNITS: tuple[str, ...] = tuple(dict.fromkeys(u for u, _ in NAMED_FAULTS))
TYPES: tuple[str, ...] = tuple(dict.fromkeys(t for _, t in NAMED_FAULTS))


def _normal(text: str) -> str:
    return text.strip().lower().replace("-", "_")


def canonical_names(unit: str, kind: str) -> tuple[str, str]:
    """(unit, type) in the plant's vocabulary; raises :class:`FaultArgumentError`."""
    u, t = _normal(unit), _normal(kind)
    u, t = UNIT_ALIASES.get(u, u), TYPE_ALIASES.get(t, t)
    if u == "ok" and UNIT_ALIASES.get(t, t) in UNITS:
        u, t = UNIT_ALIASES.get(t, t), "ok"  # `ok UNIT` clears, like `UNIT ok`
    if u not in UNITS:
        swapped = UNIT_ALIASES.get(t, t)
        if u in TYPES and swapped in UNITS:
            raise FaultArgumentError(f"write the unit first: `{swapped} {u}`, not "
                                     f"`{unit} {kind}`")
        hint = " (actuator_position faults exist only in scenario files)" if (
            u == "actuator_position") else ""
        raise FaultArgumentError(f"unknown fault unit {unit!r}{hint}; units: "
                                 f"{', '.join(UNITS)} (aliases: baro, gps, nav)")
    if (u, t) not in NAMED_FAULTS:
        valid = [k for v, k in NAMED_FAULTS if v == u]
        raise FaultArgumentError(f"unknown fault type {kind!r} for {u}; types: "
                                 f"{', '.join(valid)}")
    return u, t


def fault_command(unit: str, kind: str, severity_si: float | None = None,
                  instance: int = wire.FAULT_INSTANCE) -> wire.FaultCommand:
    """The command for a fault named on the command line, ``severity_si`` in SI.

    Raises :class:`FaultArgumentError` for an unknown name, a missing or superfluous
    severity, a severity outside the contract's range, or an instance outside 0…255. An
    instance other than 0 is sent as asked (severity unconverted); the plant answers it
    UNSUPPORTED, since every unit has one instance.
    """
    u, t = canonical_names(unit, kind)
    spec = NAMED_FAULTS[(u, t)]
    if isinstance(instance, bool) or not isinstance(instance, int) or not 0 <= instance <= 255:
        raise FaultArgumentError(f"instance must be an integer in 0..255, got {instance!r}")
    if spec.severity_unit == "ignored":
        if severity_si is not None:
            raise FaultArgumentError(f"{u} {t} takes no severity")
        severity_si = 0.0
    elif severity_si is None:
        raise FaultArgumentError(
            f"{u} {t} needs a severity ({_unit_text(spec)}, {spec.severity_range()}): "
            f"{spec.meaning}")
    if not math.isfinite(severity_si):
        raise FaultArgumentError(f"severity must be finite, got {severity_si}")
    if instance == wire.FAULT_INSTANCE:
        command = wire.FaultCommand(spec.unit, spec.type, instance,
                                    spec.severity_to_internal(float(severity_si)))
    else:
        command = wire.FaultCommand(spec.unit, spec.type, instance, float(severity_si))
    try:
        wire.encode_fault_command(command)  # the contract's range check, on the float32 value
    except wire.WireError as exc:
        raise FaultArgumentError(f"{u} {t}: {exc}") from None
    return command


def scenario_fault_command(unit: str, kind: str, severity: float = 0.0,
                           instance: int = wire.FAULT_INSTANCE) -> wire.FaultCommand:
    """The command for a scenario file's fault (plant vocabulary, internal units).

    Raises :class:`FaultArgumentError` for a fault the command link cannot carry
    (``actuator_position`` faults have no wire command).
    """
    key = (unit, kind)
    if key not in NAMED_FAULTS:
        raise FaultArgumentError(f"fault {unit}/{kind} has no MAV_CMD_INJECT_FAILURE "
                                 "command (docs/protocol.md, fault mapping)")
    spec = NAMED_FAULTS[key]
    return wire.FaultCommand(spec.unit, spec.type, int(instance),
                             0.0 if spec.severity_unit == "ignored" else float(severity))


def _unit_text(spec: wire.FaultSpec) -> str:
    return "dimensionless" if spec.severity_unit == "1" else spec.severity_unit


def fault_label(command: wire.FaultCommand) -> str:
    """Readable name in the plant's vocabulary with the severity in SI, e.g.
    ``airframe damage 0.6``, ``gyro wrong 0.002 rad/s``, ``airframe+elevator ok``."""
    spec = wire.fault_spec(command)
    if spec is None:
        return wire.fault_name(command)
    units = "+".join(dict.fromkeys(u for u, _ in spec.plant_actions))
    kind = spec.plant_actions[0][1]
    text = f"{units} {kind}"
    if spec.severity_unit != "ignored":
        unit = "" if spec.severity_unit == "1" else f" {spec.severity_unit}"
        text += f" {spec.severity_to_si(command.severity):g}{unit}"
    return text


def fault_table_text() -> str:
    """The nameable faults, one line each (for ``--help``)."""
    lines = []
    for (u, t), spec in NAMED_FAULTS.items():
        if spec.severity_unit == "ignored":
            severity = "no severity"
        elif math.isinf(spec.severity_min) and math.isinf(spec.severity_max):
            severity = f"severity {_unit_text(spec)}, any finite value"
        else:
            severity = f"severity {_unit_text(spec)} {spec.severity_range()}"
        lines.append(f"  {u} {t}: {severity}")
    return "\n".join(lines)


@dataclass(frozen=True)
class AcknowledgedFaults:
    """The faults in force as far as the acknowledged commands tell (immutable).

    Follows the plant's rules: a sensor has one fault at a time (a new one replaces it),
    elevator faults and airframe damage combine, ``ok`` clears its unit, and SYSTEM_SERVO/OK
    (``airframe ok`` or ``elevator ok``) clears the airframe and the elevator together.
    """

    faults: Mapping[tuple[str, ...], str] = field(default_factory=lambda: MappingProxyType({}))

    def apply(self, command: wire.FaultCommand) -> AcknowledgedFaults:
        """The state after ``command`` was ACCEPTED."""
        spec = wire.fault_spec(command)
        if spec is None:
            return self
        faults = dict(self.faults)
        for unit, kind in spec.plant_actions:
            if kind == "ok":
                for key in [k for k in faults if k[0] == unit]:
                    del faults[key]
            else:
                key = (unit, kind) if unit == "elevator" else (unit,)
                faults[key] = fault_label(command)
        return AcknowledgedFaults(MappingProxyType(faults))

    @property
    def active(self) -> list[str]:
        """Labels of the faults in force, sorted."""
        return sorted(self.faults.values())
