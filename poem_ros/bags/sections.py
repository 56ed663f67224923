"""
What reading and writing a bag read: the system's sections, the topics and the sim's.

Every function of :mod:`poem_ros.bags` takes a :class:`ReadsBagSections` (a Setup is one, and so
is a :class:`BagSections` built from the sections alone), so the bag layer never sees the
learning sections and imports no aggregate config.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Protocol

from poem_ros.envs.settings import ReadsSystemSections, SystemSections
from poem_ros.node_settings import SimSettings, TopicSettings

__all__ = ['ReadsBagSections', 'BagSections']


class ReadsBagSections(ReadsSystemSections, Protocol):
    """
    Anything that holds what the bag layer reads: a Setup, or :class:`BagSections`.

    The topics and joints (``topics``), the system a bag's states belong to, and ``sim``, which
    is part of a cache's key.
    """

    @property
    def topics(self) -> TopicSettings:
        """Return the ``topics`` section (names, joints, the reward function, action source)."""

    @property
    def sim(self) -> SimSettings:
        """Return the ``sim`` section (it wrote the bags a cache is kept of)."""


@dataclass(frozen=True)
class BagSections(SystemSections):
    """
    The bag layer's sections, and nothing more: a system's, the topics and the sim's.

    Built from a Setup with :meth:`of`, or by hand where a test or a tool has no config file;
    the defaults are a Setup's.
    """

    topics: TopicSettings = field(default_factory=TopicSettings)
    sim: SimSettings = field(default_factory=SimSettings)

    @classmethod
    def of(cls, reads: ReadsBagSections) -> BagSections:  # type: ignore[override]
        """Return the sections the bag layer reads, taken from a Setup (or another holder)."""
        system = SystemSections.of(reads)
        return cls(**{f.name: getattr(system, f.name) for f in fields(SystemSections)},
                   topics=reads.topics, sim=reads.sim)
