"""Core data: the validated problem, cost models, the chance check, stopping rules."""
