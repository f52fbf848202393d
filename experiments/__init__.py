"""Studies: each asks a question and answers it with a verdict (experiments/README.md)."""
