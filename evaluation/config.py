"""Run configurations: TOML read with :mod:`tomllib`, validated strictly before any work.

Every key is declared in :data:`SCHEMA` with its type, default and allowed range; an unknown key, a value of the
wrong type or an impossible range raises :class:`ConfigError` naming the key (``camera.azimuth_deg``), so a typo
never silently falls back to a default.  The validated config is a plain nested dict with every default filled in.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
import tomllib
from pathlib import Path

from anthropose_addon.estimator import skeleton
from anthropose_addon.estimator.anthropometry import POPULATIONS
from anthropose_addon.estimator.keypoints import format_sites
from anthropose_addon.estimator.methods import METHODS

from .anchors import ANCHORS

__all__ = ["ConfigError", "SCHEMA", "load_config", "validate", "missing_data", "config_hash", "REPO", "expand_sites"]

REPO = Path(__file__).resolve().parents[1]

# The estimator's methods and populations, and the harness's reference answers (evaluation/anchors.py),
# each listed once where it is defined.
__all__ += ["METHODS", "ANCHORS", "POPULATIONS"]


_NAME_RE = re.compile(r"[A-Za-z0-9_. -]{1,100}")


class ConfigError(ValueError):
    """A config that cannot be run; the message names the key."""


# key: (types, default, check) ; check(value) -> error string or None
def _num(lo=None, hi=None, lo_open=False, integer=False):
    def check(v):
        if lo is not None and (v <= lo if lo_open else v < lo):
            return f"must be {'>' if lo_open else '>='} {lo}"
        if hi is not None and v > hi:
            return f"must be <= {hi}"
        return None
    return check


def _range(lo, hi):
    def check(v):
        if len(v) != 2:
            return "must be a [min, max] pair"
        if v[0] > v[1]:
            return f"min {v[0]} is greater than max {v[1]}"
        if v[0] < lo or v[1] > hi:
            return f"must lie within [{lo}, {hi}]"
        return None
    return check


def _choice(*options):
    def check(v):
        return None if v in options else f"must be one of {', '.join(map(repr, options))}"
    return check


def _pair_pos(v):
    if len(v) != 2 or any(int(x) != x or x < 16 for x in v):
        return "must be [width, height] in pixels, each an integer >= 16"
    return None


def _methods(v):
    if not v:
        return "must name at least one method"
    bad = [m for m in v if m not in METHODS + ANCHORS]
    if bad:
        return f"unknown method {bad[0]!r}; choose from {', '.join(METHODS + ANCHORS)}"
    if len(set(v)) != len(v):
        return "lists a method twice"
    return None


def _noise(v):
    vals = v if isinstance(v, list) else [v]
    if not vals:
        return "must be a number or a non-empty list of numbers"
    for x in vals:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            return "must be a number or a list of numbers"
        if x < 0 or x > 100:
            return "each sigma must lie within [0, 100] pixels"
    return None


def expand_sites(sites) -> list[str]:
    """A click set's sites with each ``"@format"`` replaced by what that keypoint format supplies.

    ``"@coco"`` is the sites a COCO person yields (``estimator.keypoints.format_sites``: the eyes, shoulders to
    ankles, and ``at``/``sp`` from the ears'/shoulders' midpoints), so a config never restates that mapping.
    """
    out = []
    for s in sites:
        out.extend(format_sites(s[1:]) if s.startswith("@") else [s])
    return list(dict.fromkeys(out))


def _sites(v):
    for s in v:
        if s.startswith("@"):
            try:
                format_sites(s[1:])
            except ValueError as e:
                return str(e)
            continue
        if s not in skeleton.SITES:
            return f"unknown site {s!r}"
        if s not in skeleton.CLICKABLE_SITES:
            return f"site {s!r} cannot be clicked (pv is not a landmark; lc/rc sit at sp: give sp)"
    return None


def _segments(v):
    for s in v:
        if s not in skeleton.SEGMENT_NAMES:
            return f"unknown segment {s!r}"
    return None


def _datasets(v):
    for s in v:
        if s not in ("lsp", "coco"):
            return f"unknown dataset {s!r}; choose from 'lsp', 'coco'"
    if not v:
        return "must name at least one dataset"
    return None


def _populations(v):
    bad = [x for x in v if x not in POPULATIONS]
    return f"unknown population {bad[0]!r}; choose from {', '.join(POPULATIONS)}" if bad else None


def _click_sets(v):
    for name, sites in v.items():
        if not isinstance(sites, list) or any(not isinstance(x, str) for x in sites):
            return (f"set {name!r} must be a list of site names or '@format' (the sites of a keypoint format, "
                    "e.g. '@coco'); [] = every clickable site")
        err = _sites(sites)
        if err:
            return f"set {name!r}: {err}"
    return None


def _thresholds(v):
    if any(isinstance(x, bool) or not isinstance(x, (int, float)) or not 0 <= x <= 90 for x in v):
        return "each threshold must be a number of degrees within [0, 90]"
    return None


def _sources(v):
    from .bench import SITE_MAPS
    bad = [x for x in v if x not in SITE_MAPS]
    if not v or bad:
        return f"must name bench sources among {', '.join(map(repr, SITE_MAPS))}"
    return None


def _bench_click_sets(v):
    if not v or any(x not in ("lsp", "full") for x in v) or len(set(v)) != len(v):
        return "must list click sets among 'lsp', 'full', each once"
    return None


def _marks(v):
    if not v or any(not isinstance(x, bool) for x in v) or len(set(v)) != len(v):
        return "must list false (no parallel marks) and/or true (artist's marks), each once"
    return None


NUM = (int, float)
SCHEMA: dict = {
    "name": (str, None, None),
    "description": (str, "", None),
    "mode": (str, "synthetic", _choice("synthetic", "real2d", "bench")),
    "trials": (int, 100, _num(1, 1_000_000)),
    "seed": (int, 0, _num(0)),
    "workers": (int, 0, _num(0, 256)),
    "population": (str, "ansur2", _choice(*POPULATIONS)),
    "output_dir": (str, "reports", None),
    "resume": (bool, True, None),
    "data_dir": (str, "../shared/data", None),
    "subjects": {
        "kind": (str, "sampled", _choice("cadre", "sampled")),
        "max_mahalanobis": (NUM, 3.0, _num(0.0, 20.0, lo_open=True)),
        "stature_mm": (NUM, 0.0, _num(0.0, 3000.0)),
    },
    "poses": {
        "kind": (str, "uniform", _choice("uniform", "mocap", "table6", "rest")),
        "range_scale": (NUM, 1.0, _num(0.0, 1.0, lo_open=True)),
        "self_intersection": (bool, True, None),
        "max_attempts": (int, 5000, _num(1, 10_000_000)),
        "jitter_deg": (NUM, 0.0, _num(0.0, 90.0)),
        "mocap_dirs": (list, ["mocap/cmu_bvh_3dsmax"], None),
        "clips": (list, [], None),
        # take the clips of `mocap_dirs` from one side of evaluation/data/mocap_split.toml instead of `clips`
        "split": (str, "", _choice("", "prior", "bench")),
    },
    "camera": {
        "azimuth_deg": (list, [-180.0, 180.0], _range(-360, 360)),
        "elevation_deg": (list, [-20.0, 20.0], _range(-90, 90)),
        "roll_deg": (list, [-5.0, 5.0], _range(-180, 180)),
        "image": (list, [640, 480], _pair_pos),
        "margin_px": (NUM, 32.0, _num(0.0, 10_000.0)),
        # bench mode: a pinhole camera this many statures from the person's centre instead of the scaled
        # orthographic one (0: orthographic), as real photos and the CMU Panoptic dome are taken
        "distance_statures": (NUM, 0.0, _num(0.0, 1000.0)),
        # ... and the observation gives that camera's focal length (image.focal_px), as a photo's EXIF does
        "give_focal": (bool, False, None),
    },
    "observation": {
        "noise_px": ((int, float, list), 1.0, _noise),
        # the observation says how rough its clicks are (click_sd_px = the noise's SD), as an artist who knows it
        # would (without it the estimator fits clicks of unknown precision)
        "give_click_sd": (bool, False, None),
        "sites": (list, [], _sites),
        "occlusion": (NUM, 0.0, _num(0.0, 0.9)),
        "self_occlusion": (bool, False, None),
        "never_occlude": (list, ["wt"], _sites),
    },
    "parallel": {
        "threshold_deg": (NUM, 15.0, _num(0.0, 90.0)),
        "segments": (list, [], _segments),
    },
    "render": {
        "images": (int, 0, _num(0, 10_000)),
        "engine": (str, "BLENDER_WORKBENCH", _choice("BLENDER_WORKBENCH", "CYCLES", "BLENDER_EEVEE_NEXT", "BLENDER_EEVEE")),
        "scale": (NUM, 0.5, _num(0.05, 4.0)),
        "samples": (int, 8, _num(1, 4096)),
        "body_mesh": (bool, True, None),
        "panels": (bool, True, None),
        "stature_m": (NUM, 1.75, _num(0.3, 3.0, lo_open=True)),
    },
    "estimator": {
        "methods": (list, ["paper"], _methods),
        "max_hypotheses": (int, 8, _num(1, 64)),
        "options": (dict, {}, None),
    },
    # A full-factorial sweep: trial i takes the mixed-radix digits of i over the factors given (trial.trial_config).
    "sweep": {
        "population": (list, [], _populations),
        "noise_px": (list, [], _noise),
        "click_sets": (dict, {}, _click_sets),
        "parallel_threshold_deg": (list, [], _thresholds),
    },
    "bench": {
        "sources": (list, ["cmu_bvh_3dsmax", "cmu_diverse"], _sources),
        "frame_step_s": (NUM, 0.25, _num(0.0, 60.0, lo_open=True)),
        "person_px": (NUM, 400.0, _num(16.0, 10_000.0)),
        "click_sets": (list, ["lsp", "full"], _bench_click_sets),
        "marks": (list, [False, True], _marks),
        # the side of evaluation/data/mocap_split.toml the clips come from: "bench" (held out from every prior,
        # where accuracy is reported) or "prior" (the priors' own clips: tune constants there, not on the bench)
        "split": (str, "bench", _choice("bench", "prior")),
        # cmu_diverse's dummy frames: re-posed onto a real skeleton of the same split per case ("subjects"), or
        # on the dummy's own proportions ("dummy"; not a person's: evaluation/bench.py)
        "diverse_skeletons": (str, "subjects", _choice("subjects", "dummy")),
    },
    "real2d": {
        "datasets": (list, ["lsp", "coco"], _datasets),
        "lsp_limit": (int, 2000, _num(0, 2000)),
        "derive_sites": (bool, True, None),
        "threshold_deg": (NUM, 20.0, _num(0.0, 90.0)),
        "plausible_quantile": (NUM, 0.99, _num(0.5, 0.99999)),
        "photo_image_id": (int, 785, _num(0)),
    },
}


def _type_name(t):
    if isinstance(t, tuple):
        return " or ".join(x.__name__ for x in t)
    return t.__name__


def _validate(raw: dict, schema: dict, prefix: str) -> dict:
    out = {}
    for key in raw:
        if key not in schema:
            known = ", ".join(sorted(schema))
            raise ConfigError(f"unknown key {prefix + key!r} (known keys here: {known})")
    for key, spec in schema.items():
        name = prefix + key
        if isinstance(spec, dict):
            sub = raw.get(key, {})
            if not isinstance(sub, dict):
                raise ConfigError(f"{name!r} must be a table ([{name}])")
            out[key] = _validate(sub, spec, name + ".")
            continue
        types, default, check = spec
        if key not in raw:
            out[key] = copy.deepcopy(default)
            continue
        v = raw[key]
        ok_types = types if isinstance(types, tuple) else (types,)
        if isinstance(v, bool) and bool not in ok_types:
            raise ConfigError(f"{name!r} must be {_type_name(types)}, not a boolean")
        if not isinstance(v, ok_types):
            raise ConfigError(f"{name!r} must be {_type_name(types)}, got {type(v).__name__} {v!r}")
        # TOML has nan and inf; no setting means either
        if any(isinstance(x, float) and not math.isfinite(x) for x in (v if isinstance(v, list) else [v])):
            raise ConfigError(f"{name!r} must be a finite number, got {v!r}")
        if isinstance(v, list) and key not in ("noise_px",):
            pass
        if check is not None:
            if isinstance(v, list) and key.endswith(("_deg", "image")) and any(
                    isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
                raise ConfigError(f"{name!r} must be a list of numbers")
            if isinstance(v, list) and key in ("sites", "never_occlude", "segments", "methods", "datasets",
                                                "mocap_dirs", "clips", "sources", "click_sets") and any(
                    not isinstance(x, str) for x in v):
                raise ConfigError(f"{name!r} must be a list of strings")
            err = check(v)
            if err:
                raise ConfigError(f"{name!r} {err} (got {v!r})")
        out[key] = v
    return out


def validate(raw: dict, name: str = "config", check_data: bool = True) -> dict:
    """Validate a parsed TOML table; returns the full config with defaults, or raises :class:`ConfigError`.

    ``check_data``: also require the raw data the config reads (:func:`missing_data`); False checks the
    config alone (a fresh clone has no ``../shared``)."""
    cfg = _validate(raw, SCHEMA, "")
    if cfg["name"] is None:
        cfg["name"] = name
    if not _NAME_RE.fullmatch(cfg["name"]) or cfg["name"].strip(".") == "":
        raise ConfigError(f"'name' must be a plain folder name (letters, digits, '-', '_', '.'; not '.' or '..'), "
                          f"got {cfg['name']!r}: it names the run's folder inside 'output_dir'")
    opts = cfg["estimator"]["options"]
    taken = sorted({"method", "max_hypotheses", "warm_start"} & set(opts))
    if taken:
        raise ConfigError(f"'estimator.options' cannot set {taken}: use 'estimator.methods' and "
                          "'estimator.max_hypotheses'; warm_start is not a harness setting")
    from anthropose_addon.estimator.api import check_options
    from anthropose_addon.estimator.errors import AnthroposeError
    try:
        check_options(**opts)
    except AnthroposeError as e:
        raise ConfigError(f"'estimator.options': {e}") from None
    img = cfg["camera"]["image"]
    if 2 * cfg["camera"]["margin_px"] >= min(img):
        raise ConfigError(f"'camera.margin_px' {cfg['camera']['margin_px']} leaves no room in a {img[0]}x{img[1]} image")
    if cfg["render"]["images"] > cfg["trials"] and cfg["mode"] == "synthetic":
        raise ConfigError(f"'render.images' ({cfg['render']['images']}) exceeds 'trials' ({cfg['trials']})")
    for k in ("sites", "never_occlude"):
        for s in cfg["observation"][k]:
            if s in skeleton.SITES and s not in skeleton.CLICKABLE_SITES:
                raise ConfigError(f"'observation.{k}' cannot contain {s!r}")
    if cfg["poses"]["split"] and cfg["poses"]["clips"]:
        raise ConfigError("give 'poses.clips' or 'poses.split', not both")
    if cfg["camera"]["distance_statures"] and cfg["mode"] != "bench":
        raise ConfigError("'camera.distance_statures' (a perspective camera) is read in bench mode only")
    if 0 < cfg["camera"]["distance_statures"] < 1.0:
        raise ConfigError(f"'camera.distance_statures' ({cfg['camera']['distance_statures']}) must be 0 "
                          "(orthographic) or at least 1: the camera must be in front of the whole person")
    if cfg["mode"] == "bench":
        if cfg["render"]["images"]:
            raise ConfigError("'render.images' must be 0 in bench mode (the truth is a real skeleton, not our rig)")
        if cfg["trials"] % (len(cfg["bench"]["click_sets"]) * len(cfg["bench"]["marks"])):
            raise ConfigError(f"'trials' ({cfg['trials']}) must be a multiple of the number of click set x marks "
                              f"groups ({len(cfg['bench']['click_sets']) * len(cfg['bench']['marks'])}) so that "
                              "every case is run in every group")
    elif any(m in ANCHORS for m in cfg["estimator"]["methods"]) and cfg["mode"] != "synthetic":
        raise ConfigError("'estimator.methods': the anchors need a 3D truth (mode 'synthetic' or 'bench')")
    if check_data:
        missing = missing_data(cfg)
        if missing:
            raise ConfigError(f"config {cfg['name']!r} needs data that is not on this machine:\n  "
                              + "\n  ".join(missing)
                              + "\nFetch it as render_configs/README.md ('Data the configs need') says, "
                                "or point 'data_dir' at the folder that holds it.")
    return cfg


# What each kind of raw data is and where it comes from (render_configs/README.md, "Data the configs need").
_DATA_SOURCES = {
    "mocap": "CMU Graphics Lab motion capture as BVH (B. Hahne's cgspeed conversions, mocap.cs.cmu.edu)",
    "mocap/cmu_diverse": "CMU Graphics Lab motion capture retargeted onto Reallusion's Motion Dummy, as BVH "
                         "(IClone-CMU-Mocap, mocap.cs.cmu.edu)",
    "annotations2d/lsp/joints.mat": "Leeds Sports Pose joints.mat, original-size-image release "
                                    "(Johnson & Everingham 2010)",
    "annotations2d/coco/test_coco.json": "COCO 2017 person-keypoint annotations in COCO JSON (cocodataset.org)",
}


def missing_data(cfg: dict) -> list[str]:
    """One line per file or folder under ``data_dir`` that ``cfg`` reads and that does not exist
    (empty when everything is there), each naming what it is and where it comes from."""
    data = resolve(cfg["data_dir"])
    need = []
    if cfg["poses"]["kind"] == "mocap" and cfg["mode"] == "synthetic":
        need += [(d, _DATA_SOURCES["mocap"], True) for d in cfg["poses"]["mocap_dirs"]]
    if cfg["mode"] == "bench":  # the clips on the config's side of evaluation/data/mocap_split.toml
        from .bench import bench_clips
        clips = bench_clips(side=cfg["bench"]["split"])
        for fam in cfg["bench"]["sources"]:
            what = _DATA_SOURCES.get(f"mocap/{fam}", _DATA_SOURCES["mocap"])
            if not (data / "mocap" / fam).is_dir():
                need.append((f"mocap/{fam}", what, True))
            else:
                need += [(f"mocap/{fam}/{c}.bvh", f"a bench clip of {what}", False) for c in clips.get(fam, [])]
    if cfg["mode"] == "real2d":
        rc = cfg["real2d"]
        if "lsp" in rc["datasets"] and rc["lsp_limit"] > 0:
            need.append(("annotations2d/lsp/joints.mat", _DATA_SOURCES["annotations2d/lsp/joints.mat"], False))
        if "coco" in rc["datasets"]:
            need.append(("annotations2d/coco/test_coco.json", _DATA_SOURCES["annotations2d/coco/test_coco.json"],
                         False))
    return [f"{data / rel}: {what}" for rel, what, is_dir in need
            if not ((data / rel).is_dir() if is_dir else (data / rel).is_file())]


def resolve(path: str) -> Path:
    p = Path(path)
    return p if p.is_absolute() else (REPO / p).resolve()


def load_config(path, check_data: bool = True) -> dict:
    """Read and validate a TOML config file (``check_data``: see :func:`validate`)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        raw = tomllib.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text (byte {e.start}); save the config as UTF-8") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read it ({e.strerror or e})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    return validate(raw, name=path.stem, check_data=check_data)


def code_fingerprint() -> str:
    """Hash of the estimator's and the harness's code and data: a run resumes only the trials that the
    same code produced (after an edit of the solver, old rows would silently mix with new ones)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for folder in ("anthropose_addon/estimator", "evaluation"):
        for f in sorted((root / folder).rglob("*")):
            if f.suffix in (".py", ".json", ".csv") and "__pycache__" not in f.parts:
                h.update(str(f.relative_to(root)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


def config_hash(cfg: dict) -> str:
    """Hash of everything that changes the trials (not workers/resume/output/render images), and of the code."""
    c = copy.deepcopy(cfg)
    for k in ("workers", "resume", "output_dir", "description"):
        c.pop(k, None)
    c["_code"] = code_fingerprint()
    return hashlib.sha256(json.dumps(c, sort_keys=True).encode()).hexdigest()[:16]
