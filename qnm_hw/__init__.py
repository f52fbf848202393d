"""qnm-hw: quantum and neuromorphic hardware behind clean interfaces for multi-agent RL."""

__version__ = "0.2.0"
