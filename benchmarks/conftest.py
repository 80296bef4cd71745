"""Benchmark fixtures: the repository root on sys.path, cached deterministic inputs and cold estimates."""

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


class Cycle:
    """``benchmark.pedantic`` setup that hands out the next input on each round (inputs vary, order is fixed)."""

    def __init__(self, items):
        self.items, self.k = list(items), 0

    def __call__(self):
        item = self.items[self.k % len(self.items)]
        self.k += 1
        return (item,), {}


@pytest.fixture(scope="session")
def inputs():
    from benchmarks import _inputs
    return _inputs


@pytest.fixture(scope="session")
def cold_estimates(inputs):
    """(observation, estimate) of every all-sites observation, solved once and shared by the warm cases."""
    from anthropose_addon.estimator import estimate
    return [(o, estimate(o)) for o in inputs.all_sites_observations()]


def rounds(full: int, quick: int) -> int:
    from benchmarks._inputs import QUICK
    return quick if QUICK else full
