"""Path moves: insertion, local search, least-risk paths, the SAA-MILP."""
