"""Hardware: quantum (Target, compile, execute), mitigation, neuromorphic (spec, NIR, runners).

Hardware knows circuits and networks, never the forest, the agent or runs.
"""
