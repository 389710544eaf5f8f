# Charter: The I/O adapters: the MAVLink link and its framing and signing, the bearing sources,
# careful file reads. Thin: they decode, check and hand records to the flight loop.
"""I/O adapters."""
