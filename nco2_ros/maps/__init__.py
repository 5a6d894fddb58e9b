"""Occupancy maps: map I/O, the drivable lattice, geodesics and map-built problems."""
