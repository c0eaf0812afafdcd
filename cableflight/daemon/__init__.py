"""The flight-companion daemon, as parts (one concern each) wired in wiring.py:

    cable_feed.py   estimates in, attitude out, the estimator's watchdog
    route.py        the mission's points, the waypoint and leg flown, the fence
    control.py      the NMPC step, its command and record, the fence prediction (tension.py: the load cell)
    vehicle.py      mode changes, the launch, the vehicle watch
    preflight.py    the parameters and the checks before a start
    health.py       failsafe verdicts, the systemd watchdog and status
    record.py       the flight log's telemetry, flush and fsync; the event recorder
    operator_commands.py   start / stop / resume / status
    flight.py       what they share; wiring.py builds them and holds `_apply`, the one place the state changes
"""

from cableflight.daemon.wiring import Daemon

__all__ = ["Daemon"]
