# Charter: The pure core: guidance, closed forms, the bearing gate, the stage and refusal tables, pacing.
# Sans-IO: no socket, clock, file or logger; samples in, commands out.
"""The companion's pure core."""
