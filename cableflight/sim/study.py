"""The comparative study of the paper's Section VI-D (Fig. 8), in simulation.

The same 4-waypoint mission is flown three times against the plant, in the same wind and gusts, by the
same NMPC (same weights and bounds), with the cable fed back (a) as the event pipeline delivers it,
(b) as a 30 FPS frame pipeline with 33 ms inference does, (c) not at all (the NMPC sees a hanging cable).
See sim/feedback.py for what each pipeline's errors are modelled as, and why.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.config import Config
from cableflight.control.nmpc import SolverOptions, make_nmpc
from cableflight.control.ocp import spec_from_config
from cableflight.sim.closed_loop import ClosedLoopRun, Waypoint, fly
from cableflight.sim.feedback import FEEDBACK_MODELS
from cableflight.sim.plant import Plant, PlantParams, PlantState, plant_params_from_config

__all__ = ["FEEDBACK_STUDY_ARMS", "StudyArm", "feedback_study", "plot_feedback_study"]

FloatArray = npt.NDArray[np.float64]
FEEDBACK_STUDY_ARMS = ("event", "frame", "none")
CONTROL_PERIOD_S = 0.02
ALTITUDE_M = 10.0
# A 5 m square at 10 m, back to the start: four references, as in the paper's study.
MISSION = [Waypoint((5.0, 0.0, ALTITUDE_M)), Waypoint((5.0, 5.0, ALTITUDE_M)), Waypoint((0.0, 5.0, ALTITUDE_M)),
           Waypoint((0.0, 0.0, ALTITUDE_M))]


@dataclass(frozen=True, slots=True)
class StudyArm:
    """One flight of the mission: its swing and how long it took."""

    name: str
    t_s: FloatArray
    swing_deg: FloatArray
    mission_time_s: float | None

    @property
    def max_swing_deg(self) -> float:
        return float(self.swing_deg.max())

    @property
    def rms_swing_deg(self) -> float:
        return float(np.sqrt(np.mean(self.swing_deg**2)))

    def summary(self) -> dict[str, float | None]:
        return {"max_swing_deg": self.max_swing_deg, "rms_swing_deg": self.rms_swing_deg,
                "mission_time_s": self.mission_time_s}


def _plant_params(config: Config, wind_m_s: float, gust_m_s: float) -> PlantParams:
    return plant_params_from_config(config, (wind_m_s, 0.5 * wind_m_s, 0.0), gust_m_s)


def feedback_study(config: Config, seed: int = 1, duration_s: float = 45.0, wind_m_s: float = 1.0,
                   gust_m_s: float = 1.0, options: SolverOptions | None = None) -> dict[str, StudyArm]:
    """Fly MISSION once per feedback pipeline; same plant, wind, gust sequence and controller settings."""
    spec = spec_from_config(config)
    arms: dict[str, StudyArm] = {}
    for name in FEEDBACK_STUDY_ARMS:
        controller = make_nmpc(config.nmpc.backend, spec, options)
        plant = Plant(_plant_params(config, wind_m_s, gust_m_s), PlantState.at_rest([0.0, 0.0, ALTITUDE_M]), seed=seed)
        run: ClosedLoopRun = fly(controller, plant, MISSION, duration_s, CONTROL_PERIOD_S, FEEDBACK_MODELS[name],
                                 seed=seed)
        arms[name] = StudyArm(name, np.asarray(run.t_s), run.swing_deg(), run.reached_all_s)
    return arms


def plot_feedback_study(arms: dict[str, StudyArm], path: str) -> None:
    """||eta_L|| over time for each arm, as the paper's Fig. 8."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {"event": "event camera (200 Hz, 5 ms)", "frame": "frames (30 FPS, 33 ms)", "none": "no cable feedback"}
    fig, ax = plt.subplots(figsize=(10, 4))
    for name, arm in arms.items():
        ax.plot(arm.t_s, arm.swing_deg, lw=1.2, label=f"{labels.get(name, name)}: max {arm.max_swing_deg:.1f} deg")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\|\eta_L\|$ [deg]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
