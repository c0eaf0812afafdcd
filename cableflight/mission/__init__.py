"""Missions: files and their validation, the flight's states and failsafes."""
