"""The NMPC's steering point runs a fixed lead ahead of the vehicle along the leg, and stops at the waypoint."""

from __future__ import annotations

import numpy as np

from cableflight.mission.legs import lead_point

START, GOAL = np.array([0.0, 0.0, 5.0]), np.array([20.0, 0.0, 5.0])


def test_the_point_leads_the_vehicle_along_the_leg() -> None:
    np.testing.assert_allclose(lead_point(START, GOAL, np.array([4.0, 0.0, 5.0]), 2.0), [6.0, 0.0, 5.0])


def test_a_vehicle_off_the_line_is_steered_back_onto_it() -> None:
    np.testing.assert_allclose(lead_point(START, GOAL, np.array([4.0, 3.0, 6.0]), 2.0), [6.0, 0.0, 5.0])


def test_near_the_end_the_point_is_the_waypoint() -> None:
    np.testing.assert_allclose(lead_point(START, GOAL, np.array([19.0, 0.0, 5.0]), 2.0), GOAL)
    np.testing.assert_allclose(lead_point(START, GOAL, np.array([25.0, 0.0, 5.0]), 2.0), GOAL)  # overshot


def test_behind_the_start_the_point_is_one_lead_into_the_leg() -> None:
    np.testing.assert_allclose(lead_point(START, GOAL, np.array([-3.0, 0.0, 5.0]), 2.0), [2.0, 0.0, 5.0])


def test_a_climb_only_leg_leads_vertically_and_a_zero_leg_is_its_goal() -> None:
    up = np.array([0.0, 0.0, 15.0])
    np.testing.assert_allclose(lead_point(START, up, START, 2.0), [0.0, 0.0, 7.0])
    np.testing.assert_allclose(lead_point(GOAL, GOAL, START, 2.0), GOAL)
