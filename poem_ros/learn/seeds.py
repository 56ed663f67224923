"""
The named seed streams of one fit, every one derived from its single seed in this one place.

Each purpose draws from its own stream so that changing one (say, the ensemble size) leaves the
others' draws as they were. The derivations are the ones every published figure was measured with;
a switch to ``numpy.random.SeedSequence(seed).spawn`` would be the tidier derivation, and would
change every learned result, so it waits for a release that may move them.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ['Seeds']


@dataclass(frozen=True)
class Seeds:
    """Seeds of one fit (``poem fit --seed``, ``learner.seed``), one per purpose."""

    seed: int

    def mixture(self, member: int = 0) -> int:
        """
        Return the seed of EM's initialisation and dequantisation draws of a member.

        The k-means initialisation and the dequantisation draws of ensemble member ``member``.
        """
        return self.seed + 1000 * member

    def bootstrap(self, member: int = 0) -> int:
        """
        Return the episode resample of ensemble member ``member``.

        guard.ensemble_data: bootstrap.
        """
        return self.mixture(member) + 15485863

    def network(self, member: int = 0) -> int:
        """Return the initialisation, batches and held-out rows of MLP member ``member``."""
        return self.mixture(member) + 32452843

    def split(self) -> int:
        """Which episodes are held out (guard.holdout_fraction)."""
        return self.seed + 7919

    def subsample(self) -> int:
        """Which episodes a learner keeps of a bigger log (rollout.max_transitions)."""
        return self.seed + 611953

    def support(self) -> int:
        """
        Return the support states of the projected integral.

        A subsample of the logged states.
        """
        return self.seed + 104729

    def integral(self, member: int = 0) -> int:
        """
        Return the nodes of member ``member``'s transition integral.

        mc, crn, sobol, rqmc scrambles.
        """
        return self.seed + member

    def holdout_mixture(self) -> int:
        """EM of the held-out mixture."""
        return self.seed + 555

    def holdout_integral(self) -> int:
        """Return the nodes of the held-out objective's integral."""
        return self.seed + 99

    def initial_states(self) -> int:
        """Return the draw of µ0's states (initial_state.kind uniform or data)."""
        return self.seed

    def actor(self, index: int = 0) -> int:
        """
        Return torch's generator seed when actor ``index`` is initialised.

        0: the fitted actor; poem bench draws more.
        """
        return self.seed + index

    def critic(self) -> int:
        """Return the initialisation of the rollout method's value beyond the horizon."""
        return self.seed + 49979687

    def optimiser(self) -> int:
        """Return the optimiser loop's seed."""
        return self.seed

    def reference_integral(self) -> int:
        """Return the nodes of poem bench's reference integral."""
        return self.seed + 17

    def policies(self) -> int:
        """Return the gains poem gradcheck draws."""
        return self.seed
