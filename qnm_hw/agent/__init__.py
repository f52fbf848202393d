"""The agent's parts: QAOA planner and plan set, spiking Q-learner, prior, fusion, reliability."""
