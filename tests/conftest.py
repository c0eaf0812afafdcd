"""Shared fixtures: short simulated recordings, made once per test session (simulation is the slow part)."""

from __future__ import annotations

import os

# As `cableflight` itself does (cli._single_threaded_blas): BLAS threads only spin on our small matrices.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

from collections.abc import Iterator  # noqa: E402

import pytest  # noqa: E402

from cableflight.sim.scenes import OutdoorVariant, SimulatedScene, make_scene, simulate  # noqa: E402


@pytest.fixture(scope="session")
def indoor_scene() -> SimulatedScene:
    """2.5 s of the indoor rig (seed 11): enough for a swing through both turning points."""
    return simulate(make_scene("indoor", 11), 2.5, 11)


@pytest.fixture(scope="session")
def outdoor_scene() -> SimulatedScene:
    """2 s of outdoor flight (seed 12) over textured ground, about 1.6 million events/s."""
    return simulate(make_scene("outdoor", 12), 2.0, 12)


@pytest.fixture(scope="session")
def fine_ground_scene() -> SimulatedScene:
    """2 s of outdoor flight (seed 13) over ground textured to the pixel (1/f), as real ground looks."""
    return simulate(make_scene("outdoor", 13, OutdoorVariant(ground="fine")), 2.0, 13)


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Compiled solver functions go to a temporary cache, not the user's ~/.cache."""
    old = os.environ.get("CABLEFLIGHT_CACHE")
    os.environ["CABLEFLIGHT_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    yield
    if old is None:
        del os.environ["CABLEFLIGHT_CACHE"]
    else:
        os.environ["CABLEFLIGHT_CACHE"] = old
