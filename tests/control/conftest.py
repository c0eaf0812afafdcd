"""The OCP of the outdoor experiment (3.8 m cable, 8 kg vehicle, 0.5 kg load) from the default config."""

from __future__ import annotations

import numpy as np
import pytest

from cableflight.config import CableConfig, Config
from cableflight.control.nmpc import SolverOptions
from cableflight.control.ocp import OcpSpec, spec_from_config
from cableflight.sim.plant import PlantParams

LOAD_TENSION_N = 0.5 * 9.80665


@pytest.fixture(scope="session")
def spec() -> OcpSpec:
    return spec_from_config(Config(cable=CableConfig(length_m=3.8)))


@pytest.fixture(scope="session")
def interpreted() -> SolverOptions:
    """No C compilation in tests (seconds per OCP); the compiled path has its own test."""
    return SolverOptions(compile=False)


@pytest.fixture
def ideal_plant_params() -> PlantParams:
    """The plant with Eq. 5's idealisations: no delay, no drag, no wind."""
    return PlantParams(attitude_delay_s=0.0, vehicle_drag_N_s2_m2=0.0, load_drag_area_m2=0.0)


def swing_state(phi_deg: float = 0.0, theta_deg: float = 0.0) -> np.ndarray:
    x = np.zeros(13)
    x[2] = 10.0
    x[9], x[10] = np.radians(phi_deg), np.radians(theta_deg)
    return x
