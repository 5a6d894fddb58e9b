"""
The names of the library's choices and limits, in a module that imports nothing.

The command lines build their parsers from these before the library (torch)
loads, so ``--help`` is fast; the library validates against the same tuples.
"""

METHODS = ('nco2', 'baseline', 'local', 'milp', 'guided')  # solve()'s, SolveParams.method
TORCH_FREE_METHODS = ('local', 'milp')  # methods that solve without importing torch
TEAM_METHODS = ('joint', 'sequential')  # solve_team()'s, TeamParams.method
OBJECTIVES = ('reinforce_b', 'reinforce_pop')  # training and active-search losses
MAX_MAP_CELLS = 4_000_000  # GridSettings.max_cells: larger maps are refused
