"""MAVLink to ArduPilot: the one place where NED/FRD meets the project's ENU/FLU, the link, its messages."""
