"""The work behind each CLI subcommand: read inputs, call the pure core, write outputs, log.

    estimate.py   simulate-events, estimate, demo, study feedback (run_estimate: the core the benches share)
    events.py     events info / convert / view, record
    flight.py     fly, sim, sitl, mission show / upload / download, ctl, report
"""

from cableflight.commands.estimate import (
    EstimateRun,
    demo,
    estimate,
    read_attitude,
    run_estimate,
    simulate_events,
    study_feedback,
)
from cableflight.commands.events import events_convert, events_info, events_view, record, record_from_camera
from cableflight.commands.flight import (
    EXIT_MISSION_FAILED,
    ctl,
    fly,
    mission_download,
    mission_show,
    mission_upload,
    report,
    sim,
    sitl,
)

__all__ = [
    "EXIT_MISSION_FAILED",
    "EstimateRun",
    "ctl",
    "demo",
    "estimate",
    "events_convert",
    "events_info",
    "events_view",
    "fly",
    "mission_download",
    "mission_show",
    "mission_upload",
    "read_attitude",
    "record",
    "record_from_camera",
    "report",
    "run_estimate",
    "sim",
    "simulate_events",
    "sitl",
    "study_feedback",
]
