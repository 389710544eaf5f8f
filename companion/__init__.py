"""Beacon PN companion: wall-following guidance from beacon bearings (Suresh & Ratnoo 2020)."""

__version__ = "0.1.0"
