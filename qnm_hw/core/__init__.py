"""Core: errors, atomic writes, provenance, the backend registry, secrets; imports nothing above."""
