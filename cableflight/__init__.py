"""cableflight: event-camera cable-state estimation and swing-free control for ArduPilot multirotors."""

__all__ = ["__version__"]

__version__ = "0.1.0"
