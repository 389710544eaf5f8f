"""A PX4-like SITL stub: autopilot, vehicle and beacon sensor over MAVLink UDP.

Imports nothing from ``companion``.
"""
