"""Command lines: nco2-solve, nco2-mission, nco2-train and their plots."""
