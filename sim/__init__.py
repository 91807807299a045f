"""Simulated vehicles (holding-mode model, unicycle; JSBSim later) and the SITL server that
exposes any of them as a MAVLink vehicle."""
