"""Solver entry points: solve() for one robot, solve_team() for a fleet."""
