"""Command line: ``python -m anthropose_addon.estimator IN.json [-o OUT.json] [--from FORMAT [--person N]]``.

IN.json holds one observation (``anthropose.observation/1``) or a JSON array
of them; with ``--from coco|openpose|mediapipe`` it is a keypoint file of that
format instead (:mod:`.keypoints`), of which one person is estimated
(``--person N``, default the most complete; which one is said on stderr).  One observation gives one estimate; an array gives an array in the
same order, where a bad observation is answered by ``{"error": "..."}``
instead of stopping the batch.  ``-`` reads standard input.  Exit status: 0
on success (also for a batch with some errors), 1 when the single
observation is bad, 2 when the input cannot be read or parsed or the output
cannot be written (checked before the work starts).  The output is strict
JSON, written atomically: a kill leaves the previous file or the complete new one.
"""

from __future__ import annotations

import argparse
import sys

from . import keypoints
from .api import METHODS, estimate
from .errors import AnthroposeError
from .fileio import MAX_JSON_BYTES, atomic_write_text, check_writable, dumps_strict, loads_json, read_json


def _one(obs, opts):
    try:
        return estimate(obs, **opts), None
    except AnthroposeError as exc:
        return {"error": str(exc)}, str(exc)
    except Exception as exc:  # a bug must not take the rest of a batch down with it
        return {"error": f"internal error: {type(exc).__name__}: {exc}"}, str(exc)


def _observation_objects(data):
    """The JSON objects of the input (one, or those of a batch): what a command-line option may fill in.  Anything
    else is left for :func:`_one` to name."""
    return [obs for obs in (data if isinstance(data, list) else [data]) if isinstance(obs, dict)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m anthropose_addon.estimator",
                                description="Estimate proportions and 3D pose from clicked landmarks (Barron & Kakadiaris 2001).")
    p.add_argument("input", help="observation JSON file (one object or an array), or - for stdin")
    p.add_argument("-o", "--output", help="write the estimate here instead of stdout")
    p.add_argument("--method", choices=METHODS, default="paper", help="pipeline or baseline (default: paper)")
    p.add_argument("--max-hypotheses", type=int, default=8, help="distinct solutions to return (default 8)")
    p.add_argument("--indent", type=int, default=None, help="pretty-print with this indent")
    p.add_argument("--from", dest="source", choices=keypoints.FORMATS,
                   help="the input is a keypoint file of this format, not an observation")
    p.add_argument("--person", type=int, default=None,
                   help="with --from: which person of the file (0 = the first; default: the most complete)")
    p.add_argument("--image-size", type=int, nargs=2, metavar=("W", "H"),
                   help="with --from mediapipe: the photo's size in pixels, for normalised landmarks")
    p.add_argument("--focal-px", type=float, default=None, metavar="F",
                   help="the photo's focal length in pixels (focal_mm / sensor_width_mm x image width): every "
                        "observation is then seen through that pinhole camera (image.focal_px)")
    p.add_argument("--click-sd-px", type=float, default=None, metavar="S",
                   help="how far a click may be off its joint, a standard deviation in the photo's pixels: every "
                        "observation's click_sd_px (default: theirs, else 3 px for a person 400 px tall)")
    a = p.parse_args(argv)
    if not 1 <= a.max_hypotheses <= 1000:
        print("error: --max-hypotheses must be from 1 to 1000", file=sys.stderr)
        return 2
    if a.indent is not None and not 0 <= a.indent <= 16:
        print("error: --indent must be from 0 to 16", file=sys.stderr)
        return 2
    try:
        if a.output:  # before the work: a bad path must not throw the results away
            check_writable(a.output)
        if a.input == "-":
            data = loads_json(sys.stdin.buffer.read(MAX_JSON_BYTES + 1), "standard input")
        else:
            data = read_json(a.input)
    except AnthroposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if a.source is None and (a.person is not None or a.image_size):
        print("error: --person and --image-size go with --from coco|openpose|mediapipe", file=sys.stderr)
        return 2
    if a.source is not None:
        try:
            data, note = keypoints.observation_from_keypoints(data, a.source, a.person, image_size=a.image_size)
        except AnthroposeError as exc:
            print(f"error: {a.input} read as {a.source}: {exc}", file=sys.stderr)
            return 1
        print(f"{a.input}: {note}", file=sys.stderr)
    if a.focal_px is not None:
        for obs in _observation_objects(data):
            if not isinstance(obs.get("image"), dict):
                print("error: --focal-px needs the photo's size: the observation has no \"image\" "
                      "{\"width\": W, \"height\": H} (with --from mediapipe, give --image-size)", file=sys.stderr)
                return 2
            obs["image"] = dict(obs["image"], focal_px=a.focal_px)   # range-checked by the parser
    if a.click_sd_px is not None:
        for obs in _observation_objects(data):
            obs["click_sd_px"] = a.click_sd_px   # range-checked by the parser
    opts = {"method": a.method, "max_hypotheses": a.max_hypotheses}
    status = 0
    if isinstance(data, list):
        out = [_one(obs, opts)[0] for obs in data]
    else:
        out, err = _one(data, opts)
        if err is not None:
            print(f"error: {err}", file=sys.stderr)
            status = 1
    try:
        text = dumps_strict(out, indent=a.indent) + "\n"
    except AnthroposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if a.output:
        try:
            atomic_write_text(a.output, text)
        except OSError as exc:
            print(f"error: cannot write {a.output}: {exc.strerror or exc} (the previous file, if any, is unchanged)",
                  file=sys.stderr)
            return 2
    else:
        try:
            sys.stdout.write(text)
            sys.stdout.flush()
        except BrokenPipeError:  # `... | head`: the reader left, nothing to report
            return status
    return status


if __name__ == "__main__":
    sys.exit(main())
