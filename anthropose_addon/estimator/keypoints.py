"""Keypoints people already have, as observations: COCO, OpenPose and MediaPipe-style JSON, and LSP's joints.

Pure format logic.  Each reader takes the parsed JSON and returns every person in it as a :class:`Person`
(landmarks in pixels, origin top-left, y down); :func:`observation_from_keypoints` picks one and returns an
``anthropose.observation/1`` dict, which the caller validates with :func:`.formats.parse_observation` like any
other observation.  docs/formats.md ("Importing keypoints") lists what is accepted.

Mappings onto the stick model's sites (one definition each, here):

- ``at`` (ear level) is the midpoint of the two ears, ``sp`` (the sternal notch) the midpoint of the two
  shoulders (the clavicles are close to horizontal: ANSUR II puts the acromion 2 mm below the notch);
  OpenPose's "Neck" keypoint is that same shoulder midpoint, so it is ``sp``.
- a foot's tip ``lf``/``rf`` is OpenPose's big toe and MediaPipe's foot index; the base of the middle finger
  ``lhd``/``rhd`` is the midpoint of MediaPipe's index and pinky knuckles.
- the nose, mouth, heels and hip centre have no site and are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ObservationError

__all__ = ["FORMATS", "Person", "COCO_KEYPOINT_SITES", "LSP_JOINT_SITES", "OPENPOSE_BODY25_SITES",
           "OPENPOSE_COCO18_SITES", "MEDIAPIPE_POSE_SITES", "format_sites", "SITE_MIDPOINTS", "add_midpoint_sites", "landmarks_from_coco", "detect_format", "read_people",
           "choose_person", "observation_from_keypoints"]

#: The formats :func:`read_people` reads.
FORMATS = ("coco", "openpose", "mediapipe")

#: COCO person keypoints, in COCO's order (nose, eyes, ears, shoulders, elbows, wrists, hips, knees, ankles),
#: mapped to sites; None where the stick model has no site (ears: ``at`` from both, see the module doc).
COCO_KEYPOINT_SITES = (None, "ly", "ry", None, None, "ls", "rs", "le", "re", "lw", "rw", "lh", "rh", "lk", "rk",
                       "la", "ra")
_COCO_EARS, _COCO_SHOULDERS = (3, 4), (5, 6)
#: LSP / LSP-extended joints, in LSP's order; "neck" is the sternal notch ``sp``, "head top" the vertex ``vx``.
LSP_JOINT_SITES = ("ra", "rk", "rh", "lh", "lk", "la", "rw", "re", "rs", "ls", "le", "lw", "sp", "vx")
#: OpenPose BODY_25 (Nose, Neck, RShoulder, RElbow, RWrist, LShoulder, LElbow, LWrist, MidHip, RHip, RKnee,
#: RAnkle, LHip, LKnee, LAnkle, REye, LEye, REar, LEar, LBigToe, LSmallToe, LHeel, RBigToe, RSmallToe, RHeel).
OPENPOSE_BODY25_SITES = (None, "sp", "rs", "re", "rw", "ls", "le", "lw", None, "rh", "rk", "ra", "lh", "lk", "la",
                         "ry", "ly", None, None, "lf", None, None, "rf", None, None)
_BODY25_EARS = (17, 18)
#: OpenPose COCO-18 (Nose, Neck, RShoulder, RElbow, RWrist, LShoulder, LElbow, LWrist, RHip, RKnee, RAnkle, LHip,
#: LKnee, LAnkle, REye, LEye, REar, LEar).
OPENPOSE_COCO18_SITES = (None, "sp", "rs", "re", "rw", "ls", "le", "lw", "rh", "rk", "ra", "lh", "lk", "la",
                         "ry", "ly", None, None)
_COCO18_EARS = (16, 17)
#: MediaPipe Pose's 33 landmarks (0 nose, 1-3 left eye inner/centre/outer, 4-6 right eye, 7-8 ears, 9-10 mouth,
#: 11-16 shoulders, elbows, wrists, 17-22 pinky/index/thumb knuckles, 23-28 hips, knees, ankles, 29-30 heels,
#: 31-32 foot index), left before right.
MEDIAPIPE_POSE_SITES = (None, None, "ly", None, None, "ry", None, None, None, None, None, "ls", "rs", "le", "re",
                        "lw", "rw", None, None, None, None, None, None, "lh", "rh", "lk", "rk", "la", "ra", None,
                        None, "lf", "rf")
#: Sites placed at the midpoint of two keypoints, per format: site -> (index, index).
_MIDPOINTS = {
    "coco": {"at": _COCO_EARS, "sp": _COCO_SHOULDERS},
    "body25": {"at": _BODY25_EARS},
    "coco18": {"at": _COCO18_EARS},
    "mediapipe": {"at": (7, 8), "sp": (11, 12), "lhd": (17, 19), "rhd": (18, 20)},
}
#: The module doc's midpoint rule in sites: ``sp`` (the sternal notch) is the shoulders' midpoint.
SITE_MIDPOINTS = {"sp": ("ls", "rs")}


def add_midpoint_sites(landmarks: dict) -> list[str]:
    """Add to ``landmarks`` (site -> [x, y]) each :data:`SITE_MIDPOINTS` site it lacks but has both ends of.

    For annotations with shoulders but no neck (an occluded LSP neck).  Returns the sites added.
    """
    added = []
    for site, (a, b) in SITE_MIDPOINTS.items():
        if site not in landmarks and a in landmarks and b in landmarks:
            landmarks[site] = ((np.asarray(landmarks[a]) + np.asarray(landmarks[b])) / 2).tolist()
            added.append(site)
    return added


#: Each format's site table (index -> site), for :func:`format_sites`.
_TABLES = {"coco": COCO_KEYPOINT_SITES, "body25": OPENPOSE_BODY25_SITES, "coco18": OPENPOSE_COCO18_SITES,
           "mediapipe": MEDIAPIPE_POSE_SITES, "lsp": LSP_JOINT_SITES}


def format_sites(fmt: str) -> tuple[str, ...]:
    """The sites a person of keypoint format ``fmt`` can supply: its table's and its midpoints' (e.g. COCO's
    ``at`` and ``sp``), in the order of the table then the midpoints.

    ``fmt``: ``"coco"``, ``"body25"``, ``"coco18"`` (OpenPose), ``"mediapipe"`` or ``"lsp"``.
    """
    if fmt not in _TABLES:
        raise ValueError(f"unknown keypoint format {fmt!r}; known: {', '.join(_TABLES)}")
    sites = [s for s in _TABLES[fmt] if s] + list(_MIDPOINTS.get(fmt, ()))
    return tuple(dict.fromkeys(sites))


#: MediaPipe's own visibility cut: a landmark below it is treated as not seen.
MEDIAPIPE_MIN_VISIBILITY = 0.5


@dataclass
class Person:
    """One person of a keypoint file.

    Attributes
    ----------
    landmarks : dict[str, list[float]]
        Site -> ``[x, y]`` pixels (origin top-left, y down); only keypoints the file marks as seen.
    area : float
        Area in pixels^2 of the landmarks' bounding box (the size used to break ties).
    label : str
        Where in the file the person is (``"annotation 442619"``, ``"people[2]"``).
    image : (width, height) or None
        The size of the person's image when the file states it per person (COCO's ``images``).
    """

    landmarks: dict
    area: float
    label: str
    image: tuple | None = None


def _landmarks(kp: np.ndarray, sites, seen: np.ndarray, midpoints: dict) -> dict:
    """``kp`` (n, 2) pixels, ``seen`` (n,) bool -> site -> [x, y] through ``sites`` and ``midpoints``."""
    lm = {sites[j]: kp[j].tolist() for j in range(len(sites)) if sites[j] and seen[j]}
    for site, (a, b) in midpoints.items():
        if site not in lm and seen[a] and seen[b]:
            lm[site] = ((kp[a] + kp[b]) / 2).tolist()
    return lm


def _person(lm: dict, label: str, image=None) -> Person:
    area = 0.0
    if len(lm) >= 2:
        P = np.array(list(lm.values()))
        area = float(np.prod(P.max(axis=0) - P.min(axis=0)))
    return Person(lm, area, label, image)


def _array(values, n_cols: int, what: str) -> np.ndarray:
    try:
        a = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ObservationError(f"{what} must hold numbers only") from None
    if a.ndim == 1 and a.size % n_cols == 0:
        a = a.reshape(-1, n_cols)
    if a.ndim != 2 or a.shape[1] != n_cols:
        raise ObservationError(f"{what} must be a flat list of {n_cols}-tuples, got shape {np.shape(values)}")
    if not np.all(np.isfinite(a)):
        raise ObservationError(f"{what} holds NaN or infinity")
    return a


def landmarks_from_coco(keypoints) -> dict[str, list[float]]:
    """Landmarks from one COCO person annotation's ``keypoints`` (17 x (x, y, v), flat or (17, 3)).

    Labelled keypoints (v > 0, visible or not) map through :data:`COCO_KEYPOINT_SITES`; ``at`` and ``sp``
    are the ears' and shoulders' midpoints when both are labelled (module doc).
    """
    kp = _array(keypoints, 3, "COCO 'keypoints'")
    if len(kp) != 17:
        raise ObservationError(f"COCO 'keypoints' must hold 17 keypoints (51 numbers), got {len(kp)}")
    return _landmarks(kp[:, :2], COCO_KEYPOINT_SITES, kp[:, 2] > 0, _MIDPOINTS["coco"])


# --- the readers ------------------------------------------------------------------------------------------
def _coco_people(doc, image_name: str | None) -> list[Person]:
    if isinstance(doc, dict):
        anns = doc["annotations"] if "annotations" in doc else [doc]  # a file of one annotation
    else:
        anns = doc
    if isinstance(anns, dict):
        anns = [anns]
    if not isinstance(anns, list) or not all(isinstance(a, dict) and "keypoints" in a for a in anns):
        raise ObservationError("a COCO keypoint file holds 'annotations': a list of objects with 'keypoints'")
    images = doc.get("images") if isinstance(doc, dict) else None
    images = {im.get("id"): im for im in images if isinstance(im, dict)} if isinstance(images, list) else {}
    if image_name and images:
        ids = {i for i, im in images.items() if str(im.get("file_name", "")).rsplit("/", 1)[-1] == image_name}
        if ids:  # the photo loaded in Blender is one of the file's images: only its people
            anns = [a for a in anns if a.get("image_id") in ids]
    people = []
    for k, a in enumerate(anns):
        label = f"annotation {a['id']}" if "id" in a else f"annotations[{k}]"
        im = images.get(a.get("image_id"), {})
        if "image_id" in a and len(images) > 1:
            label += f" (image {im.get('file_name', a['image_id'])})"
        size = (float(im["width"]), float(im["height"])) if "width" in im and "height" in im else None
        people.append(_person(landmarks_from_coco(a["keypoints"]), label, size))
    return people


def _openpose_people(doc) -> list[Person]:
    people = doc.get("people") if isinstance(doc, dict) else None
    if not isinstance(people, list):
        raise ObservationError("an OpenPose file holds 'people': a list of objects with 'pose_keypoints_2d'")
    out = []
    for k, p in enumerate(people):
        if not isinstance(p, dict) or "pose_keypoints_2d" not in p:
            raise ObservationError(f"OpenPose people[{k}] has no 'pose_keypoints_2d'")
        kp = _array(p["pose_keypoints_2d"], 3, f"OpenPose people[{k}].pose_keypoints_2d")
        if len(kp) == 25:
            sites, mid = OPENPOSE_BODY25_SITES, _MIDPOINTS["body25"]
        elif len(kp) == 18:
            sites, mid = OPENPOSE_COCO18_SITES, _MIDPOINTS["coco18"]
        else:
            raise ObservationError(f"OpenPose people[{k}].pose_keypoints_2d has {len(kp)} keypoints: BODY_25 "
                                   f"(75 numbers) and COCO-18 (54 numbers) are read")
        out.append(_person(_landmarks(kp[:, :2], sites, kp[:, 2] > 0, mid), f"people[{k}]"))
    return out


def _image_size(doc, image_size):
    """(width, height) from the file (``image`` {width, height}, or ``image_width``/``image_height``), else
    ``image_size``, else None."""
    if isinstance(doc, dict):
        img = doc.get("image")
        if isinstance(img, dict) and "width" in img and "height" in img:
            return float(img["width"]), float(img["height"])
        if "image_width" in doc and "image_height" in doc:
            return float(doc["image_width"]), float(doc["image_height"])
    return (float(image_size[0]), float(image_size[1])) if image_size else None


def _mediapipe_people(doc, image_size) -> tuple[list[Person], tuple | None]:
    poses = None
    if isinstance(doc, dict):
        for key in ("pose_landmarks", "landmarks", "people"):
            if isinstance(doc.get(key), list):
                poses = doc[key]
                break
    elif isinstance(doc, list):
        poses = doc
    if not poses:
        raise ObservationError("a MediaPipe-style file holds 'pose_landmarks': a list of 33 {x, y, visibility} "
                               "objects (one person) or a list of such lists (several)")
    if isinstance(poses[0], dict):
        poses = [poses]
    size = _image_size(doc, image_size)
    coords = doc.get("coordinates", "auto") if isinstance(doc, dict) else "auto"
    if coords not in ("auto", "normalized", "pixels"):
        raise ObservationError(f"'coordinates' must be \"normalized\" or \"pixels\", got {coords!r}")
    out = []
    for k, pose in enumerate(poses):
        if not isinstance(pose, list) or len(pose) != 33 or not all(isinstance(p, dict) for p in pose):
            raise ObservationError(f"MediaPipe pose {k} must be a list of 33 landmark objects "
                                   f"{{x, y[, z, visibility]}}, got {type(pose).__name__} of {len(pose)}"
                                   if isinstance(pose, list) else f"MediaPipe pose {k} must be a list")
        try:
            xy = np.array([[float(p["x"]), float(p["y"])] for p in pose])
            vis = np.array([float(p.get("visibility", 1.0)) for p in pose])
        except (KeyError, TypeError, ValueError):
            raise ObservationError(f"MediaPipe pose {k}: every landmark needs numeric 'x' and 'y'") from None
        if not np.all(np.isfinite(xy)) or not np.all(np.isfinite(vis)):
            raise ObservationError(f"MediaPipe pose {k} holds NaN or infinity")
        normalised = coords == "normalized" or (coords == "auto" and np.all(np.abs(xy) <= 2.0))
        if normalised:
            if size is None:
                raise ObservationError("MediaPipe landmarks are normalised to [0, 1]: give the image size in "
                                       "the file (\"image\": {\"width\": W, \"height\": H}) or load the photo "
                                       "first; or mark pixel coordinates with \"coordinates\": \"pixels\"")
            xy = xy * np.array(size)
        out.append(_person(_landmarks(xy, MEDIAPIPE_POSE_SITES, vis >= MEDIAPIPE_MIN_VISIBILITY,
                                      _MIDPOINTS["mediapipe"]), f"pose {k}"))
    return out, size


def detect_format(doc) -> str:
    """``'anthropose'``, ``'coco'``, ``'openpose'`` or ``'mediapipe'`` from the parsed JSON's shape."""
    if isinstance(doc, dict):
        if isinstance(doc.get("landmarks"), dict) or str(doc.get("format", "")).startswith("anthropose."):
            return "anthropose"
        if "annotations" in doc or "keypoints" in doc:
            return "coco"
        if isinstance(doc.get("people"), list) and all(isinstance(p, dict) and "pose_keypoints_2d" in p
                                                      for p in doc["people"]):
            return "openpose"
        if any(isinstance(doc.get(k), list) for k in ("pose_landmarks", "landmarks", "people")):
            return "mediapipe"
    if isinstance(doc, list) and doc:
        first = doc[0]
        if isinstance(first, dict) and "keypoints" in first:
            return "coco"
        if isinstance(first, (dict, list)) and ("x" in first if isinstance(first, dict) else True):
            return "mediapipe"
        if isinstance(first, dict) and isinstance(first.get("landmarks"), dict):
            return "anthropose"
    raise ObservationError("cannot tell the file's format: expected an Anthropose observation ('landmarks' "
                           "mapping), COCO keypoints ('annotations'), OpenPose ('people' with "
                           "'pose_keypoints_2d') or MediaPipe-style ('pose_landmarks')")


def read_people(doc, fmt: str, image_name: str | None = None, image_size=None) -> tuple[list[Person], tuple]:
    """Every person of a keypoint file.

    Parameters
    ----------
    doc : dict or list
        The parsed JSON.
    fmt : {'coco', 'openpose', 'mediapipe'}
    image_name : str, optional
        File name of the photo: a COCO file with several images keeps only that image's people.
    image_size : (width, height), optional
        Pixel size of the photo, for normalised MediaPipe coordinates (the file's own size wins).

    Returns
    -------
    people : list of Person
    size : (width, height) or None
        The image size the file states for all its people (MediaPipe's ``image``), if any; COCO's is per
        person (:attr:`Person.image`).
    """
    if fmt == "coco":
        return _coco_people(doc, image_name), None
    if fmt == "openpose":
        return _openpose_people(doc), _image_size(doc, None)
    if fmt == "mediapipe":
        return _mediapipe_people(doc, image_size)
    raise ObservationError(f"unknown keypoint format {fmt!r}; one of {', '.join(FORMATS)}")


def choose_person(people: list[Person], person: int | None = None) -> tuple[int, str]:
    """Index of the person to use, and a sentence saying which and why.

    ``person`` None picks the most complete person (most landmarks), the largest on ties.
    """
    if not people:
        raise ObservationError("the file holds no person")
    n = len(people)
    if person is not None:
        if not 0 <= person < n:
            raise ObservationError(f"person {person} does not exist: the file holds {n} "
                                   f"{'person' if n == 1 else 'people'} (0 to {n - 1})")
        return person, (f"person {person} of {n} ({people[person].label}, {len(people[person].landmarks)} "
                        f"keypoints)")
    k = max(range(n), key=lambda i: (len(people[i].landmarks), people[i].area))
    if n == 1:
        return k, f"the file's one person ({len(people[k].landmarks)} keypoints)"
    return k, (f"the file holds {n} people; took person {k} ({people[k].label}), the most complete "
               f"({len(people[k].landmarks)} keypoints); choose another with person = 0..{n - 1}")


def observation_from_keypoints(doc, fmt: str = "auto", person: int | None = None, image_name: str | None = None,
                               image_size=None) -> tuple[dict, str]:
    """One person of a COCO / OpenPose / MediaPipe-style file as an observation dict.

    Returns ``(observation, note)``: the ``anthropose.observation/1`` dict (validate it with
    :func:`.formats.parse_observation`) and a sentence naming the person taken.  ``fmt`` ``'auto'`` detects
    the format (:func:`detect_format`); see :func:`read_people` and :func:`choose_person` for the rest.
    """
    from .formats import OBSERVATION_FORMAT
    if fmt == "auto":
        fmt = detect_format(doc)
        if fmt == "anthropose":
            raise ObservationError("this is already an Anthropose observation: read it as one, not as keypoints")
    try:
        people, size = read_people(doc, fmt, image_name=image_name, image_size=image_size)
    except (TypeError, ValueError, KeyError, AttributeError, IndexError) as e:  # a shape the readers do not name
        raise ObservationError(f"not a well-formed {fmt} keypoint file ({type(e).__name__}: {e}); "
                               f"docs/formats.md shows the layout read") from None
    k, note = choose_person(people, person)
    lm = people[k].landmarks
    if not lm:
        raise ObservationError(f"{people[k].label} has no keypoint the stick model uses")
    obs = {"format": OBSERVATION_FORMAT, "landmarks": lm}
    size = people[k].image or size or image_size
    if size is not None:
        obs["image"] = {"width": int(round(size[0])), "height": int(round(size[1]))}
    return obs, note
