"""The observation (input) and estimate (output) formats, version 1.

See ``docs/formats.md``.  :func:`parse_observation` validates a JSON-shaped
dict and returns an :class:`Observation`; every problem raises
:class:`~.errors.ObservationError` with a message that names it and says
how to fix it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import skeleton as sk
from .anthropometry import DEFAULT_POPULATION, POPULATIONS
from .errors import ObservationError
# Defined in keypoints.py (the one home of the other tools' keypoint formats); re-exported for existing imports.
from .keypoints import COCO_KEYPOINT_SITES, LSP_JOINT_SITES, landmarks_from_coco  # noqa: F401

__all__ = ["OBSERVATION_FORMAT", "ESTIMATE_FORMAT", "Observation", "parse_observation",
           "observation_to_dict", "CLICKABLE_SITES", "POPULATION_NAMES",
           "parallel_ends", "projected_length", "landmarks_outside", "MIN_SITES", "MAX_COORD_PX", "MAX_IMAGE_SIDE", "COCO_KEYPOINT_SITES", "LSP_JOINT_SITES", "landmarks_from_coco"]

OBSERVATION_FORMAT = "anthropose.observation/1"
ESTIMATE_FORMAT = "anthropose.estimate/1"
#: The populations an observation may name (anthropometry's list).
POPULATION_NAMES = POPULATIONS
#: The distinct sites a user can click (skeleton's list); ``lc``/``rc`` are accepted too and become ``sp``.
CLICKABLE_SITES = sk.CLICKABLE_SITES

_KNOWN_KEYS = {"format", "image", "landmarks", "parallel", "population", "depth", "name", "meta", "click_sd_px"}


@dataclass
class Observation:
    """A validated observation.

    Attributes
    ----------
    landmarks : dict[str, ndarray (2,)]
        Clicked sites -> pixel position (origin top-left, y down).
    parallel : tuple[str, ...]
        Segments marked as nearly parallel to the image plane.
    population : str
    image : tuple[int, int] or None
        (width, height) in pixels.
    depth : dict[str, int]
        Forced depth sign per segment: +1 toward the camera, -1 away.
    warnings : list[str]
        Problems that do not stop the estimate (e.g. a landmark outside the image).
    focal_px : float or None
        The photo's focal length in pixels (``image.focal_px``): the estimate then uses the pinhole camera
        instead of the scaled orthographic one (:class:`.camera.ScaledOrthographic`).
    click_sd_px : float or None
        How far a click may be from the site it marks: the standard deviation of a click, in the photo's
        pixels (``click_sd_px``).  None: the estimator's default (``api.DEFAULT_CLICK_SD_PX``).
    """

    landmarks: dict[str, np.ndarray]
    parallel: tuple[str, ...] = ()
    population: str = DEFAULT_POPULATION
    image: tuple[int, int] | None = None
    depth: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    name: str | None = None
    focal_px: float | None = None
    click_sd_px: float | None = None

    @property
    def sites(self) -> tuple[str, ...]:
        """Clicked sites in :data:`skeleton.SITES` order."""
        return tuple(s for s in sk.SITES if s in self.landmarks)


#: Largest |coordinate| accepted, in pixels.  No photo is a million pixels wide, and Blender stores
#: landmarks as 32-bit floats, exact to 1/16 px up to here.
MAX_COORD_PX = 1e6
#: Largest image side accepted, in pixels (the add-on's Load Photo limit is lower).
MAX_IMAGE_SIDE = 100_000
#: Fewer clicked sites than this cannot fix a scale, a rotation and a pose (checked by ``estimate``
#: and, before it starts one, by the add-on).
MIN_SITES = 3
#: Smallest extent of the clicks (largest side of their bounding box), in pixels: below it the
#: rounding of the clicks is as large as the body.
MIN_EXTENT_PX = 2.0


def _number(value, what: str) -> float:
    """A finite float from a JSON number (booleans are not numbers; huge integers are refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ObservationError(f"{what} must be a number, got {_short(value)}")
    try:
        f = float(value)
    except OverflowError:
        raise ObservationError(f"{what} is too large for a number ({len(str(abs(int(value))))} digits)") from None
    if not math.isfinite(f):
        raise ObservationError(f"{what} is not a finite number ({_short(value)}): NaN or infinity; give its pixel position")
    return f


def _short(value, n=60) -> str:
    r = repr(value)
    return r if len(r) <= n else r[:n] + "..."


def _finite_point(site, value) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ObservationError(
            f"landmark {site!r} must be [x, y] in pixels, got {_short(value)}; "
            "leave a site out of 'landmarks' if it is not visible")
    p = np.array([_number(value[0], f"landmark {site!r} x"), _number(value[1], f"landmark {site!r} y")])
    if np.any(np.abs(p) > MAX_COORD_PX):
        raise ObservationError(
            f"landmark {site!r} at {p.tolist()} is more than {MAX_COORD_PX:.0e} pixels from the origin: "
            "give pixel positions in the photo (origin top-left, y down)")
    return p


def landmarks_outside(landmarks, image) -> list[str]:
    """Warnings for landmarks far outside an image of size ``image`` = (width, height) in pixels.

    A click may lie a little outside the photo (a foot cut by the frame), so the tolerance is half the
    image on each side.
    """
    w, h = image
    return [f"landmark {n!r} at {[round(float(v), 1) for v in p]} lies far outside the {w}x{h} image: "
            "check that the landmarks belong to this photo"
            for n, p in landmarks.items()
            if not (-0.5 * w <= p[0] <= 1.5 * w and -0.5 * h <= p[1] <= 1.5 * h)]


def _image_size(im) -> tuple[int, int]:
    if not isinstance(im, dict) or not {"width", "height"} <= set(im):
        raise ObservationError("'image' must be {\"width\": W, \"height\": H} in pixels, got " + _short(im))
    extra = sorted(set(im) - {"width", "height", "focal_px"})
    if extra:
        raise ObservationError(f"unknown key(s) {extra[:5]} in 'image'; it holds 'width', 'height' and, "
                               "optionally, 'focal_px'")
    w, h = _number(im["width"], "image width"), _number(im["height"], "image height")
    if not (1 <= w <= MAX_IMAGE_SIDE and 1 <= h <= MAX_IMAGE_SIDE):
        raise ObservationError(f"image size must be 1 to {MAX_IMAGE_SIDE} pixels a side, got {w:g} x {h:g}")
    if w != int(w) or h != int(h):
        raise ObservationError(f"image size must be whole pixels, got {w:g} x {h:g}")
    return int(w), int(h)


#: The range of ``click_sd_px`` (photo pixels): below a hundredth of a pixel nobody clicks, and a click SD of
#: ten thousand pixels says nothing.
CLICK_SD_RANGE_PX = (0.01, 1e4)


def _click_sd_px(v) -> float | None:
    """The SD of a click in photo pixels (``click_sd_px``), or None."""
    if v is None:
        return None
    try:
        sd = _number(v, "click_sd_px")
    except ObservationError:
        sd = math.nan
    lo, hi = CLICK_SD_RANGE_PX
    if not lo <= sd <= hi:
        raise ObservationError(f"'click_sd_px' must be how far a click may be off its site, in pixels ({lo:g} to "
                               f"{hi:g}), got {_short(v)} (about 1-2 px for careful clicks on a sharp photo, more for "
                               "annotations or detector keypoints; leave it out for the default)")
    return sd


def _focal_px(im) -> float | None:
    """The photo's focal length in pixels (``image.focal_px``), or None."""
    if not isinstance(im, dict) or im.get("focal_px") is None:
        return None
    f = _number(im["focal_px"], "image focal_px")
    if not 1.0 <= f <= 1e6:
        raise ObservationError(f"'image.focal_px' must be the focal length in pixels, 1 to 1e6, got {f:g} (from a "
                               "lens: focal_mm / sensor_width_mm x image width in pixels; leave it out if unknown)")
    return float(f)


def parallel_ends(seg: str) -> tuple[str, ...]:
    """Clicked sites needed to measure the projected length of ``seg``.

    The pelvis centre ``pv`` cannot be clicked, but it is the midpoint of the
    hip joints (LHP = RHP), so ``LT`` is measured from ``wt`` to the hips'
    midpoint and ``LHP``/``RHP`` as half the hip-to-hip distance.
    """
    if seg == "LT":
        return ("wt", "lh", "rh")
    if seg in ("LHP", "RHP"):
        return ("lh", "rh")
    return sk.segment_sites(seg)


def projected_length(landmarks, seg: str) -> float:
    """Image length in pixels of segment ``seg`` from clicked ``landmarks``."""
    if seg == "LT":
        return float(np.linalg.norm(landmarks["wt"] - 0.5 * (landmarks["lh"] + landmarks["rh"])))
    if seg in ("LHP", "RHP"):
        return float(0.5 * np.linalg.norm(landmarks["lh"] - landmarks["rh"]))
    a, b = parallel_ends(seg)
    return float(np.linalg.norm(landmarks[b] - landmarks[a]))


def _parse_landmarks(raw, warnings: list) -> dict[str, np.ndarray]:
    """Site -> pixel of the clicks: checked, lc/rc folded into sp, distinct and spread out."""
    if not isinstance(raw, dict) or not raw:
        raise ObservationError("'landmarks' must be a non-empty object: site id -> [x, y] in pixels")
    landmarks: dict[str, np.ndarray] = {}
    for site, value in raw.items():
        if site not in sk.SITES:
            raise ObservationError(
                f"unknown site {_short(site)}; sites are {', '.join(sk.OBSERVABLE_SITES)}")
        if site in sk.DERIVED_SITES:
            raise ObservationError("'pv' (the pelvis centre) is not a visible landmark: click the hips 'lh' and 'rh'")
        if value is None or (isinstance(value, (list, tuple)) and len(value) == 0):
            continue  # an empty entry means "not clicked"
        landmarks[site] = _finite_point(site, value)
    # lc/rc sit at sp: fold them in.
    for c, at in sk.COINCIDENT_SITES.items():
        if c in landmarks:
            p = landmarks.pop(c)
            if at not in landmarks:
                landmarks[at] = p
            elif np.linalg.norm(landmarks[at] - p) > 0.5:
                warnings.append(f"'{c}' sits at '{at}' in this model; the click for '{c}' was ignored")
    if not landmarks:
        raise ObservationError("no landmark was given: click at least the sites of two segments")
    names = list(landmarks)
    pts = np.array([landmarks[n] for n in names])
    if len(pts) > 1:
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        i, j = np.triu_indices(len(pts), 1)
        bad = np.nonzero(d[i, j] < 1e-6)[0]
        if bad.size:
            a, b = names[i[bad[0]]], names[j[bad[0]]]
            raise ObservationError(
                f"landmarks {a!r} and {b!r} are at the same pixel {landmarks[a].tolist()}: "
                "two different body sites cannot coincide; move one or leave it out")
        extent = float(np.max(pts.max(axis=0) - pts.min(axis=0)))
        if extent < MIN_EXTENT_PX:
            raise ObservationError(
                f"the landmarks span only {extent:.3g} pixels: a body cannot be measured at that size; "
                "give the clicks in pixels of the photo")
    return landmarks


def _parse_parallel(parallel_raw, landmarks) -> tuple[str, ...]:
    """The segments marked parallel: known, measurable from the clicks, each once."""
    if parallel_raw is None:
        parallel_raw = []
    if not isinstance(parallel_raw, (list, tuple)):
        raise ObservationError("'parallel' must be a list of segment ids, e.g. [\"LUA\", \"LLA\"]")
    parallel = []
    for seg in parallel_raw:
        if not isinstance(seg, str) or seg not in sk.SEGMENT_NAMES:
            raise ObservationError(
                f"unknown segment {_short(seg)} in 'parallel'; segments are {', '.join(sk.SEGMENT_NAMES)}")
        missing = [e for e in parallel_ends(seg) if e not in landmarks]
        if missing:
            raise ObservationError(
                f"segment {seg!r} is marked parallel but its end site(s) {missing} were not clicked: "
                "click them or unmark the segment")
        if projected_length(landmarks, seg) < 1.0:
            raise ObservationError(
                f"segment {seg!r} is marked parallel to the image plane but its projection is shorter than a pixel: "
                "a segment parallel to the image shows its full length; unmark it")
        if seg not in parallel:
            parallel.append(seg)
    return tuple(parallel)


def _parse_depth(depth_raw) -> dict[str, int]:
    """Segment -> forced depth sign (+1 toward the camera, -1 away); "" entries are free."""
    if depth_raw is None:
        depth_raw = {}
    if not isinstance(depth_raw, dict):
        raise ObservationError("'depth' must be an object of segment id -> \"toward\" or \"away\", "
                               f"e.g. {{\"LLA\": \"toward\"}}; got {_short(depth_raw)}")
    depth: dict[str, int] = {}
    for seg, v in depth_raw.items():
        if seg not in sk.SEGMENT_NAMES:
            raise ObservationError(f"unknown segment {_short(seg)} in 'depth'; segments are {', '.join(sk.SEGMENT_NAMES)}")
        if v == "":
            continue  # "" = not forced (what the add-on stores for a free segment)
        if v not in ("toward", "away"):
            raise ObservationError(f"'depth' of {seg!r} must be \"toward\" or \"away\", got {_short(v)}")
        depth[seg] = 1 if v == "toward" else -1
    return depth


def parse_observation(data) -> Observation:
    """Validate an observation dict (``anthropose.observation/1``).

    The one parser of the format: the CLI, the add-on and the harness all
    call it.  Every field's type, range and finiteness is checked; problems
    that do not stop an estimate (a landmark far outside the image, a
    clavicle click away from ``sp``) become :attr:`Observation.warnings`.

    Raises
    ------
    ObservationError
        Unknown keys, sites or segments, non-numeric, non-finite or absurd
        coordinates (booleans are not numbers), parallel segments whose end
        sites were not clicked, coincident clicks of two different sites,
        clicks spanning less than :data:`MIN_EXTENT_PX`, an unknown
        population, a bad image size, a ``depth`` that is not an object of
        segment -> "toward"/"away".
    """
    if not isinstance(data, dict):
        raise ObservationError(f"an observation must be a JSON object, got {type(data).__name__}")
    unknown = [k for k in data if k not in _KNOWN_KEYS]
    if unknown:
        raise ObservationError(
            f"unknown key(s) {[str(k) for k in unknown[:10]]}{f' and {len(unknown) - 10} more' if len(unknown) > 10 else ''}"
            f" in the observation; known keys: {sorted(_KNOWN_KEYS)}")
    fmt = data.get("format", OBSERVATION_FORMAT)
    if fmt != OBSERVATION_FORMAT:
        hint = (" (that is an estimate, not an observation)"
                if isinstance(fmt, str) and fmt.startswith("anthropose.estimate") else "")
        raise ObservationError(f"format {_short(fmt)} is not supported: expected {OBSERVATION_FORMAT!r}{hint}")
    name = data.get("name")
    if name is not None and not isinstance(name, str):
        raise ObservationError(f"'name' must be a string, got {_short(name)}")
    warnings: list[str] = []

    landmarks = _parse_landmarks(data.get("landmarks"), warnings)
    image = focal = None
    if data.get("image") is not None:
        image = _image_size(data["image"])
        focal = _focal_px(data["image"])
        warnings.extend(landmarks_outside(landmarks, image))

    parallel = _parse_parallel(data.get("parallel"), landmarks)
    population = data.get("population")
    if population is None:
        population = DEFAULT_POPULATION
    if not isinstance(population, str) or population not in POPULATION_NAMES:
        raise ObservationError(f"unknown population {_short(population)}; choose one of {', '.join(POPULATION_NAMES)}")

    depth = _parse_depth(data.get("depth"))

    return Observation(landmarks=landmarks, parallel=parallel, population=population,
                       image=image, depth=depth, warnings=warnings, name=name, focal_px=focal,
                       click_sd_px=_click_sd_px(data.get("click_sd_px")))


def observation_to_dict(obs: Observation) -> dict:
    """The JSON form of an :class:`Observation`."""
    out = {"format": OBSERVATION_FORMAT,
           "landmarks": {s: [float(obs.landmarks[s][0]), float(obs.landmarks[s][1])] for s in obs.sites},
           "parallel": list(obs.parallel), "population": obs.population}
    if obs.image:
        out["image"] = {"width": obs.image[0], "height": obs.image[1]}
        if obs.focal_px is not None:
            out["image"]["focal_px"] = float(obs.focal_px)
    if obs.depth:
        out["depth"] = {k: ("toward" if v > 0 else "away") for k, v in obs.depth.items()}
    if obs.click_sd_px is not None:
        out["click_sd_px"] = float(obs.click_sd_px)
    if obs.name:
        out["name"] = obs.name
    return out
