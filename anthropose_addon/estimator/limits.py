"""Joint limits: the range of every rotational DOF of the stick model.

The paper (§3.2) bounds each rotational degree of freedom by a lower and an
upper limit "to restrict the pose estimation to plausible human postures".
The limits live in ``data/joint_limits.csv`` (one row per DOF of
:data:`.skeleton.DOFS`, in that order, angles in degrees with the sign
convention of :mod:`.skeleton`: positive = ``Dof.motion``); each end cites its
source.  ``docs/joint-limits.md`` explains every number and how the clinical
single-plane ranges map onto the model's Euler angles.

Everything here works in **radians** except the ``*_deg`` attributes.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from . import skeleton
from .errors import AnthroposeError

__all__ = [
    "DEFAULT_PATH", "COLUMNS", "DofLimit", "JointLimits",
    "joint_limits", "within_limits", "clip_to_limits", "DEFINITION_SLACK_DEG", "fitting_limits",
]

#: Range the fit adds beyond a DOF's anatomical limits, in degrees ``(below lower, above upper)``, where the
#: DOF aims a segment whose distal site is placed by convention rather than by anatomy.  The model's toe tip is
#: the anatomical one (ANSUR foot length, pitched ``skeleton.FOOT_PITCH_DEG`` down: a shoe tip on the floor);
#: motion-capture skeletons end the foot higher and shorter, at the markers on the forefoot.  In the model's
#: terms the clips on the prior side of ``evaluation/data/mocap_split.toml`` (both families) need a median
#: 26 deg of dorsiflexion, 77 % of frames past the anatomical 20 and the 95th percentile at 39; a toe clicked
#: there could only be reached by tilting the foot out of the image plane (depth invented to fit the click).
#: The rig's constraints use the same range (``docs/joint-limits.md``, "Where a site is a convention").
DEFINITION_SLACK_DEG: dict[str, tuple[float, float]] = {
    "la.dorsiflexion": (0.0, 20.0), "ra.dorsiflexion": (0.0, 20.0),
}

#: The CSV shipped with the package (resolved relative to this module, so it
#: works wherever the package is installed, e.g. as ``bl_ext.<repo>.anthropose``).
DEFAULT_PATH: Path = Path(__file__).resolve().parent / "data" / "joint_limits.csv"

#: Columns the CSV must have, in this order.
COLUMNS: tuple[str, ...] = (
    "dof_id", "joint", "dof", "min_deg", "max_deg", "motion_positive",
    "motion_negative", "source_min", "source_max", "notes",
)


@dataclass(frozen=True)
class DofLimit:
    """One row of the limits table (angles in degrees)."""

    dof_id: str
    joint: str
    dof: str
    min_deg: float
    max_deg: float
    motion_positive: str
    motion_negative: str
    source_min: str
    source_max: str
    notes: str

    @property
    def lower(self) -> float:
        """Lower limit in radians."""
        return math.radians(self.min_deg)

    @property
    def upper(self) -> float:
        """Upper limit in radians."""
        return math.radians(self.max_deg)


@dataclass(frozen=True)
class JointLimits:
    """Limits of all DOFs, aligned with :data:`.skeleton.DOF_IDS`.

    Attributes
    ----------
    dof_ids : tuple of str
        :data:`.skeleton.DOF_IDS` (the order of every array here).
    lower, upper : ndarray, shape (41,)
        Limits in radians.
    lower_deg, upper_deg : ndarray, shape (41,)
        The same in degrees, as written in the CSV.
    by_dof : dict[str, DofLimit]
        Each row by DOF id (``'ls.flexion'``).
    sources : dict[str, tuple[str, str]]
        ``(source_min, source_max)`` citations by DOF id.
    path : str
        The CSV the table was read from.
    """

    dof_ids: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    lower_deg: np.ndarray
    upper_deg: np.ndarray
    by_dof: dict[str, DofLimit]
    sources: dict[str, tuple[str, str]]
    path: str

    def within(self, angles_rad, tol: float = 0.0):
        """Same as :func:`within_limits` with these limits."""
        return within_limits(angles_rad, tol=tol, limits=self)

    def clip(self, angles_rad) -> np.ndarray:
        """Same as :func:`clip_to_limits` with these limits."""
        return clip_to_limits(angles_rad, limits=self)

    def violations(self, angles_rad, tol: float = 0.0) -> list[str]:
        """DOF ids of a single pose (shape (41,)) that lie outside the limits by more than ``tol``."""
        a = _as_angles(angles_rad, len(self.dof_ids))
        if a.ndim != 1:
            raise AnthroposeError(f"violations() takes one pose of shape ({len(self.dof_ids)},), got {a.shape}")
        bad = (a < self.lower - tol) | (a > self.upper + tol)
        return [self.dof_ids[i] for i in np.flatnonzero(bad)]


def _fail(path, msg) -> AnthroposeError:
    return AnthroposeError(f"joint limits table {path}: {msg}")


def _number(path, row_no, dof_id, column, text) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise _fail(path, f"row {row_no} ({dof_id}): {column} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise _fail(path, f"row {row_no} ({dof_id}): {column} {text!r} is not finite")
    return value


def _load(path: Path) -> JointLimits:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            header = tuple(reader.fieldnames or ())
            records = list(reader)
    except OSError as e:
        raise _fail(path, f"cannot be read ({e.strerror or e})") from None
    if header != COLUMNS:
        raise _fail(path, f"columns are {list(header)}, expected {list(COLUMNS)}")

    dofs = {d.id: d for d in skeleton.DOFS}
    rows: dict[str, DofLimit] = {}
    for row_no, rec in enumerate(records, start=2):  # row 1 is the header
        if None in rec or any(rec.get(c) is None for c in COLUMNS):
            raise _fail(path, f"row {row_no}: wrong number of fields")
        dof_id = rec["dof_id"].strip()
        if dof_id not in dofs:
            raise _fail(path, f"row {row_no}: {dof_id!r} is not a DOF of the skeleton "
                              f"(known: {', '.join(skeleton.DOF_IDS)})")
        if dof_id in rows:
            raise _fail(path, f"row {row_no}: {dof_id} appears more than once")
        d = dofs[dof_id]
        if (rec["joint"].strip(), rec["dof"].strip()) != (d.joint, d.name):
            raise _fail(path, f"row {row_no} ({dof_id}): joint/dof columns "
                              f"{rec['joint']!r}/{rec['dof']!r} do not match the id")
        lo = _number(path, row_no, dof_id, "min_deg", rec["min_deg"])
        hi = _number(path, row_no, dof_id, "max_deg", rec["max_deg"])
        if not lo < hi:
            raise _fail(path, f"row {row_no} ({dof_id}): min_deg {lo:g} is not below max_deg {hi:g}")
        if not lo <= 0.0 <= hi:
            raise _fail(path, f"row {row_no} ({dof_id}): [{lo:g}, {hi:g}] excludes 0, "
                              "so the rest (anatomical) pose would be infeasible")
        for col in ("source_min", "source_max"):
            if not rec[col].strip():
                raise _fail(path, f"row {row_no} ({dof_id}): {col} is empty; every limit needs a source")
        rows[dof_id] = DofLimit(
            dof_id=dof_id, joint=d.joint, dof=d.name, min_deg=lo, max_deg=hi,
            motion_positive=rec["motion_positive"].strip(),
            motion_negative=rec["motion_negative"].strip(),
            source_min=rec["source_min"].strip(), source_max=rec["source_max"].strip(),
            notes=rec["notes"].strip(),
        )
    missing = [i for i in skeleton.DOF_IDS if i not in rows]
    if missing:
        raise _fail(path, f"no row for {', '.join(missing)}")

    ids = tuple(skeleton.DOF_IDS)
    lower_deg = np.array([rows[i].min_deg for i in ids])
    upper_deg = np.array([rows[i].max_deg for i in ids])
    for a in (lower_deg, upper_deg):
        a.setflags(write=False)
    lower, upper = np.radians(lower_deg), np.radians(upper_deg)
    for a in (lower, upper):
        a.setflags(write=False)
    return JointLimits(
        dof_ids=ids, lower=lower, upper=upper, lower_deg=lower_deg, upper_deg=upper_deg,
        by_dof={i: rows[i] for i in ids},
        sources={i: (rows[i].source_min, rows[i].source_max) for i in ids},
        path=str(path),
    )


@lru_cache(maxsize=8)
def _cached(path: str) -> JointLimits:
    return _load(Path(path))


def joint_limits(path: str | Path | None = None) -> JointLimits:
    """The joint limits table, validated and cached.

    Parameters
    ----------
    path : str or Path, optional
        A CSV with the columns of :data:`COLUMNS`; the packaged
        ``data/joint_limits.csv`` when omitted.

    Returns
    -------
    JointLimits
        Arrays aligned with :data:`.skeleton.DOF_IDS`.

    Raises
    ------
    AnthroposeError
        If the file cannot be read, its columns are wrong, a DOF of the
        skeleton is missing, unknown or repeated, a number is not finite,
        ``min_deg >= max_deg``, 0 lies outside ``[min_deg, max_deg]`` (the
        rest pose must be feasible), or a source is empty.  The message names
        the file and the row.
    """
    p = DEFAULT_PATH if path is None else Path(path)
    return _cached(str(p.resolve()))


@lru_cache(maxsize=8)
def _fitting(path: str) -> JointLimits:
    lim = _cached(path)
    lo, hi = lim.lower_deg.copy(), lim.upper_deg.copy()
    for dof, (below, above) in DEFINITION_SLACK_DEG.items():
        k = lim.dof_ids.index(dof)
        lo[k] -= below
        hi[k] += above
    lower, upper = np.radians(lo), np.radians(hi)
    for a in (lo, hi, lower, upper):
        a.setflags(write=False)
    return replace(lim, lower_deg=lo, upper_deg=hi, lower=lower, upper=upper)


def fitting_limits(path: str | Path | None = None) -> JointLimits:
    """The limits the estimator fits within and the rig's constraints hold: :func:`joint_limits` widened by
    :data:`DEFINITION_SLACK_DEG` where a DOF aims a site placed by convention (``by_dof`` and ``sources`` stay
    the anatomical table's).  Cached; ``path`` as for :func:`joint_limits`."""
    p = DEFAULT_PATH if path is None else Path(path)
    return _fitting(str(p.resolve()))


def _as_angles(angles_rad, n: int) -> np.ndarray:
    a = np.asarray(angles_rad, dtype=float)
    if a.ndim == 0 or a.shape[-1] != n:
        raise AnthroposeError(f"joint angles must have shape (..., {n}) in skeleton.DOF_IDS order, got {a.shape}")
    return a


def within_limits(angles_rad, tol: float = 0.0, limits: JointLimits | None = None):
    """Whether joint angles lie within the limits.

    Parameters
    ----------
    angles_rad : array_like, shape (41,) or (..., 41)
        Joint angles in radians, :data:`.skeleton.DOF_IDS` order.
    tol : float, optional
        Slack in radians allowed beyond each limit (default 0).
    limits : JointLimits, optional
        Defaults to :func:`joint_limits`.

    Returns
    -------
    bool or ndarray of bool
        A bool for one pose, an array of shape ``angles.shape[:-1]`` otherwise.
        NaN angles count as outside.
    """
    lim = joint_limits() if limits is None else limits
    a = _as_angles(angles_rad, len(lim.dof_ids))
    ok = np.all((a >= lim.lower - tol) & (a <= lim.upper + tol), axis=-1)
    return bool(ok) if a.ndim == 1 else ok


def clip_to_limits(angles_rad, limits: JointLimits | None = None) -> np.ndarray:
    """Joint angles clipped into ``[lower, upper]`` (radians, same shape as given).

    Parameters
    ----------
    angles_rad : array_like, shape (41,) or (..., 41)
        Joint angles in radians, :data:`.skeleton.DOF_IDS` order.
    limits : JointLimits, optional
        Defaults to :func:`joint_limits`.

    Returns
    -------
    ndarray
        A new float array.
    """
    lim = joint_limits() if limits is None else limits
    a = _as_angles(angles_rad, len(lim.dof_ids))
    return np.clip(a, lim.lower, lim.upper)
