"""
What the learning pieces read, section by section: a model's, a problem's, the limits', a run's.

Each builder of :mod:`poem_ros.learn` says which of these it takes. A Setup holds them all; a
test or a tool may hand over any object with just the sections named. What writes a whole run
(:mod:`poem_ros.learn.run`, an estimator's ``fit``) takes :class:`ReadsRunSections`: it also
records the whole config in the run's config.yaml, so in practice it is handed a Setup.
"""

from __future__ import annotations

from typing import Any, Protocol

from poem_ros.bags.sections import ReadsBagSections
from poem_ros.baselines.settings import BaselineSettings
from poem_ros.core.settings import (MixtureSettings, NopgSettings, QValueSettings,
                                    TransitionSettings)
from poem_ros.envs.settings import BehaviorSettings
from poem_ros.learn.settings import (AveragerSettings, GuardSettings, OptimizerSettings,
                                     PolicySettings, RolloutSettings)
from poem_ros.node_settings import LearnerSettings, PolicyServerSettings

__all__ = ['ReadsModelSections', 'ReadsProblemSections', 'ReadsLimitSections', 'ReadsRunSections']


class ReadsModelSections(ReadsBagSections, Protocol):
    """What fitting the mixture and its value features reads, beside the system's sections."""

    @property
    def mixture(self) -> MixtureSettings:
        """Return the ``mixture`` section (components, EM, the state map)."""

    @property
    def qvalue(self) -> QValueSettings:
        """Return the ``qvalue`` section (the closed-form Bellman solve)."""

    @property
    def guard(self) -> GuardSettings:
        """Return the ``guard`` section (the density trust region)."""


class ReadsProblemSections(ReadsModelSections, Protocol):
    """What building an estimator's objective and its actor reads: the model's and the search's."""

    @property
    def method(self) -> str:
        """Return the estimator's name (``method``)."""

    @property
    def transition(self) -> TransitionSettings:
        """Return the ``transition`` section (the learned f̂)."""

    @property
    def nopg(self) -> NopgSettings:
        """Return the ``nopg`` section (the kernel estimator)."""

    @property
    def averager(self) -> AveragerSettings:
        """Return the ``averager`` section."""

    @property
    def rollout(self) -> RolloutSettings:
        """Return the ``rollout`` section."""

    @property
    def behavior(self) -> BehaviorSettings:
        """Return the ``behavior`` section (the logged behaviour an actor may start from)."""

    @property
    def policy(self) -> PolicySettings:
        """Return the ``policy`` section (the actor's shape)."""

    @property
    def optimizer(self) -> OptimizerSettings:
        """Return the ``optimizer`` section."""


class ReadsLimitSections(ReadsBagSections, Protocol):
    """What the command limits read: the system and joints, and the policy server's limits."""

    @property
    def policy_server(self) -> PolicyServerSettings:
        """Return the ``policy_server`` section (rates, margins, the command kind)."""


class ReadsRunSections(ReadsProblemSections, ReadsLimitSections, Protocol):
    """What fitting a run reads: a problem's sections, the baselines', the learner's, every key."""

    @property
    def baselines(self) -> BaselineSettings:
        """Return the ``baselines`` section (the d3rlpy methods' steps)."""

    @property
    def learner(self) -> LearnerSettings:
        """Return the ``learner`` section (the key runs are signed with)."""

    def to_tree(self) -> dict[str, Any]:
        """Return every key of the config, nested: what the run's config.yaml records."""
