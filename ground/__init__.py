"""The ground station: tlog, live status, signed fault injection (``hfv ground``).

``telemetry_log`` (the tlog writer and reader), ``fault_commands`` (fault names ↔
MAV_CMD_INJECT_FAILURE), ``schedule`` (commands until answered, a scenario's schedule),
``status`` (what the station knows, as text) are plain code; ``station`` is the shell
(sockets, clock, argv, signals, terminal).
"""
