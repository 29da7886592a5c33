"""Plant side of the HFV hardware-in-the-loop emulator.

Internal unit system (everything in ``hil``, ``onboard`` and ``tools`` cores):
feet, slugs, seconds, pounds-force, radians, per foot of span (the model is 2-D).
MAVLink fields are SI; the only conversion boundary is :mod:`hil.wire`, using the
constants in :mod:`hil.units`.

Modules an onboard computer may import (the published model and the wire):
``units``, ``parameters``, ``state``, ``atmosphere``, ``aerodynamics``, ``propulsion``,
``dynamics``, ``trim``, ``integrator``, ``wire``, ``link``.
Plant-truth modules it must never import: ``effects``, ``faults``, ``sensors``,
``actuators``, ``scenario``, ``plant``, ``plant_process``.
"""
