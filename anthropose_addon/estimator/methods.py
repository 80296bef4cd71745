"""The estimator's methods: the paper's pipeline and the two baselines, each as one policy.

Every difference between the methods is a field of :class:`MethodPolicy`, so Step 2
(:mod:`.lengths`) and the steps after it ask the policy and never compare method names.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MethodPolicy", "POLICIES", "METHODS", "policy"]


@dataclass(frozen=True)
class MethodPolicy:
    """What one method does differently.

    Attributes
    ----------
    name : str
    anthropometric : bool
        Step 2 of the paper: the cadre model q* chosen from the segments marked parallel, length
        bounds of ``length_sigmas`` population SDs around it and the covering-ratio bands.  Without
        it the lengths start at the population mean, free within x0.6..x1.65, with no bands.
    priors : bool
        The additions to the paper's objective: the proportion prior, the pose prior's pull, the
        flatness and parallel terms and the robust loss on the clicks.  The baselines stay the
        paper's plain objective.
    optimise : bool
        Step 4 (the minimisation over lengths and angles) runs; without it the lengths are known
        and the candidates of Step 3 are the answer (Taylor 2000).
    minimum_scale : bool
        Start from the smallest scale at which every clicked segment is feasible (Taylor's), not
        from the marked segments' scale.
    """

    name: str
    anthropometric: bool
    priors: bool
    optimise: bool
    minimum_scale: bool


#: ``paper``: the full pipeline.  ``unconstrained``: the same minimisation from the population mean
#: without the anthropometric constraints.  ``taylor``: Taylor 2000: known (population-mean) lengths,
#: the minimum feasible scale, every depth-sign combination, no optimisation.
POLICIES: dict[str, MethodPolicy] = {p.name: p for p in (
    MethodPolicy("paper", anthropometric=True, priors=True, optimise=True, minimum_scale=False),
    MethodPolicy("unconstrained", anthropometric=False, priors=False, optimise=True, minimum_scale=False),
    MethodPolicy("taylor", anthropometric=False, priors=False, optimise=False, minimum_scale=True),
)}

#: The method names, the paper's first.
METHODS: tuple[str, ...] = tuple(POLICIES)


def policy(method: str | MethodPolicy) -> MethodPolicy:
    """The policy of a method name (a policy is returned as is)."""
    return method if isinstance(method, MethodPolicy) else POLICIES[method]
