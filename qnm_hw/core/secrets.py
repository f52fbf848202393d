"""Keeping the IBM Quantum token out of every output.

The token comes from ``QISKIT_IBM_TOKEN`` or Qiskit's saved account. Anything the platform
prints, logs or writes that could echo a library message goes through :func:`redact`.
"""

from __future__ import annotations

import os

TOKEN_ENV = "QISKIT_IBM_TOKEN"
_MASK = "<redacted>"


def known_secrets() -> list[str]:
    """Secret values this process knows about (never logged; used only for redaction)."""
    values = []
    token = os.environ.get(TOKEN_ENV, "")
    if len(token) >= 4:
        values.append(token)
    return values


def redact(text: str, extra: list[str] | tuple[str, ...] = ()) -> str:
    """Replace every known secret value in ``text`` by a mask."""
    for secret in [*known_secrets(), *extra]:
        if secret and len(secret) >= 4:
            text = text.replace(secret, _MASK)
    return text
