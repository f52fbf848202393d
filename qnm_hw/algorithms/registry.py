"""The registry of algorithms: entry points of the group ``qnm_hw.algorithms``.

Implementations are published under the entry-point group (``pyproject.toml``), like backends,
so no list is kept by hand; every registered ``NAME`` also runs shielded as ``NAME+shield``
(:mod:`qnm_hw.algorithms.shielded`). Apart from :mod:`qnm_hw.algorithms.base` so that the
interface and the shielded wrapper do not import each other.
"""

from __future__ import annotations

from functools import cache
from importlib import metadata

from qnm_hw.algorithms.base import ENTRY_POINT_GROUP, SHIELD_SUFFIX, Algorithm
from qnm_hw.algorithms.shielded import shielded_class
from qnm_hw.core.errors import ConfigError


@cache
def algorithm_names() -> tuple[str, ...]:
    """Every registered algorithm name (each also runs shielded, as ``NAME+shield``)."""
    return tuple(sorted(ep.name for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)))


def is_algorithm_name(name: str) -> bool:
    """``name`` is a registered algorithm or ``REGISTERED+shield``."""
    return name.removesuffix(SHIELD_SUFFIX) in algorithm_names()


def load_algorithm(name: str) -> type[Algorithm]:
    """The :class:`Algorithm` class registered as ``name``; ``NAME+shield``: NAME, shielded."""
    base = name.removesuffix(SHIELD_SUFFIX)
    eps = {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    if base not in eps:
        raise ConfigError(
            f"unknown algorithm {name!r}; choose one of {', '.join(sorted(eps))} "
            f"(each also as NAME{SHIELD_SUFFIX})"
        )
    cls = eps[base].load()
    if not (isinstance(cls, type) and issubclass(cls, Algorithm)):
        raise ConfigError(f"entry point {base} = {eps[base].value} is not an Algorithm")
    if base == name:
        return cls
    return shielded_class(cls)
