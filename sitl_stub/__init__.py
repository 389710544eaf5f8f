"""A PX4-like (or ArduCopter-like) SITL stub: autopilot, vehicle and beacon sensor over MAVLink UDP.

Imports nothing from ``companion``.
"""
