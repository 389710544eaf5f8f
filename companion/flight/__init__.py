# Charter: The flight loop (runner) and the simulated flight against the stub (simulate): where the
# core and the adapters meet.
"""The flight loop."""
