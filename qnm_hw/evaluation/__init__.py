"""Evaluation: compare, evidence of learning, report, bundle export and port checks."""
