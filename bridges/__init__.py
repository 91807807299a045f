"""Transports: MAVLink autopilot adapters and Zenoh state links."""
