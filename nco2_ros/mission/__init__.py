"""The closed loop: the risk ledger, the mission decision, simulated missions."""
