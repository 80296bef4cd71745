"""A batched, damped Gauss-Newton (Levenberg-Marquardt) for many independent least-squares problems.

It knows nothing of the problem: the caller gives the residuals and normal equations of every lane,
and which parameters are free and which have a bounded step.  Inequality constraints are expected as
hinge residuals that are zero inside the feasible set, so the iteration itself is unconstrained; this
avoids the stalls of projected steps that strand a joint on its limit in the wrong basin.

Why not ``scipy.optimize.least_squares``: it solves one problem per call with a Python loop around
it; one trf solve of one torso took 120 ms against a few ms for a whole batch here (``docs/solver.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["levenberg_marquardt", "LMResult", "MAX_ITER", "GAIN", "SMALL_STEP", "NO_DESCENT"]

#: Per-lane stop reasons (:attr:`LMResult.status`).
MAX_ITER, GAIN, SMALL_STEP, NO_DESCENT = 0, 1, 2, 3
_REASONS = {MAX_ITER: "iteration limit reached", GAIN: "cost gain below tolerance",
            SMALL_STEP: "step below tolerance", NO_DESCENT: "no descent step (damping exhausted)"}


@dataclass
class LMResult:
    """The outcome of :func:`levenberg_marquardt`, like ``scipy.optimize.OptimizeResult``.

    Attributes
    ----------
    x : ndarray, shape (B, p)
        Final parameters of every lane.
    cost : ndarray, shape (B,)
        Sum of squared residuals at ``x``.
    iterations : ndarray of int, shape (B,)
        Iterations each lane took part in.
    status : ndarray of int, shape (B,)
        Why each lane stopped: :data:`GAIN`, :data:`SMALL_STEP`, :data:`NO_DESCENT` or :data:`MAX_ITER`.
    converged : ndarray of bool, shape (B,)
        Lanes stopped by a tolerance (gain or step), not by the iteration limit or the damping.
    message : str
        The stop reasons and how many lanes each.
    nfev : int
        Calls of the residual function (batched; trial steps and accepted steps).
    """

    x: np.ndarray
    cost: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    message: str
    nfev: int

    @property
    def converged(self) -> np.ndarray:
        return (self.status == GAIN) | (self.status == SMALL_STEP)

    @property
    def success(self) -> bool:
        return bool(self.converged.all())


def _damped_step(H, g, lam, step_limited, max_step):
    """Solve ``(H + lam diag(d)) step = -g`` per lane, rotations clipped to ``max_step``.

    ``d`` is the Marquardt scaling ``diag(H)``, floored so that weakly observed parameters are still damped.
    """
    d = np.einsum("bpp->bp", H)
    d = np.maximum(d, 1e-6 * d.max(axis=1, keepdims=True) + 1e-12)
    A = H.copy()
    i = np.arange(H.shape[1])
    A[:, i, i] += lam[:, None] * d
    step = -np.linalg.solve(A, g[..., None])[..., 0]
    # Rotations change by at most max_step per step: the model is far from linear beyond.
    if step_limited.any():
        big = np.abs(step[:, step_limited]).max(axis=1)
        step *= np.minimum(1.0, max_step / np.maximum(big, 1e-300))[:, None]
    return step


def levenberg_marquardt(fun, X, free, max_iter=40, tol=1e-4, step_limited=None, max_step=0.5) -> LMResult:
    """Levenberg-Marquardt on a batch of independent least-squares problems ("lanes").

    Parameters
    ----------
    fun : callable
        ``fun(X, lanes, free)`` for the rows ``lanes`` of the batch (``X`` holds those rows) returns
        ``(r, H, g)``: the residuals (b, m) and the normal equations ``J^T J`` and ``J^T r`` over the free
        parameter indices ``free``.  A trial step's normal equations are kept when the step is accepted.
    X : ndarray, shape (B, p)
        Starting points (not modified).
    free : ndarray of bool, shape (p,)
        Parameters that may change.
    max_iter : int
    tol : float
        A lane stops when an accepted step gains less than ``tol`` of its cost (plus 1e-3: costs are
        squared pixels, and a thousandth of a pixel squared changes nothing visible).  1e-3 saved a
        seventh of the residual evaluations but stopped the cold solve short on flat length valleys: a
        warm re-solve of the unchanged clicks then moved the lengths by 3.8 % (the rig would jump at the
        first drag; tests/test_estimator.py::test_warm_re_solve_of_an_unchanged_observation_stays).
    step_limited : ndarray of bool, shape (p,), optional
        Parameters (rotations) whose change per step is at most ``max_step``.
    max_step : float

    Returns
    -------
    LMResult
    """
    X = np.array(X, dtype=float)
    B, p = X.shape
    fi = np.flatnonzero(free)
    limited = np.zeros(fi.size, dtype=bool) if step_limited is None else np.asarray(step_limited)[fi]
    r, H, g = fun(X, np.arange(B), fi)
    nfev = 1
    cost = np.einsum("bm,bm->b", r, r)
    lam = np.full(B, 1e-3)
    status = np.full(B, MAX_ITER)
    iterations = np.zeros(B, dtype=int)
    active = np.ones(B, dtype=bool)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        iterations[idx] += 1
        step = _damped_step(H[idx], g[idx], lam[idx], limited, max_step)
        Xt = X[idx].copy()
        Xt[:, fi] += step
        # The trial point's normal equations come with its residuals: nearly every step is accepted
        # (61 calls for 30 iterations on a cold solve), so this saves a second call per iteration.
        rt, Ht, gt = fun(Xt, idx, fi)
        ct = np.einsum("bm,bm->b", rt, rt)
        nfev += 1
        ok = ct < cost[idx]
        acc, rej = idx[ok], idx[~ok]
        gain = cost[acc] - ct[ok]
        if acc.size:
            X[acc] = Xt[ok]
            H[acc], g[acc], cost[acc] = Ht[ok], gt[ok], ct[ok]
        lam[acc] = np.maximum(lam[acc] * 0.3, 1e-9)
        lam[rej] *= 8.0
        small_gain = gain <= tol * cost[acc] + 1e-3
        small_step = np.abs(step[ok]).max(axis=1) < 1e-7
        status[acc[small_step]] = SMALL_STEP
        status[acc[small_gain]] = GAIN
        status[rej[lam[rej] > 1e10]] = NO_DESCENT
        active[acc[small_gain | small_step]] = False
        active[rej[lam[rej] > 1e10]] = False
    counts = {k: int((status == k).sum()) for k in _REASONS}
    message = "; ".join(f"{_REASONS[k]}: {n} of {B} lanes" for k, n in counts.items() if n)
    return LMResult(X, cost, iterations, status, message, nfev)
