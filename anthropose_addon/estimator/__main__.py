"""Command line: ``python -m anthropose_addon.estimator IN.json [-o OUT.json]``.

IN.json holds one observation (``anthropose.observation/1``) or a JSON array
of them.  One observation gives one estimate; an array gives an array in the
same order, where a bad observation is answered by ``{"error": "..."}``
instead of stopping the batch.  ``-`` reads standard input.  Exit status: 0
on success (also for a batch with some errors), 1 when the single
observation is bad, 2 when the input cannot be read or parsed.
"""

from __future__ import annotations

import argparse
import json
import sys

from .api import METHODS, estimate
from .errors import AnthroposeError


def _one(obs, opts):
    try:
        return estimate(obs, **opts), None
    except AnthroposeError as exc:
        return {"error": str(exc)}, str(exc)
    except Exception as exc:  # a bug must not take the rest of a batch down with it
        return {"error": f"internal error: {type(exc).__name__}: {exc}"}, str(exc)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m anthropose_addon.estimator",
                                description="Estimate proportions and 3D pose from clicked landmarks (Barron & Kakadiaris 2001).")
    p.add_argument("input", help="observation JSON file (one object or an array), or - for stdin")
    p.add_argument("-o", "--output", help="write the estimate here instead of stdout")
    p.add_argument("--method", choices=METHODS, default="paper", help="pipeline or baseline (default: paper)")
    p.add_argument("--max-hypotheses", type=int, default=8, help="distinct solutions to return (default 8)")
    p.add_argument("--indent", type=int, default=None, help="pretty-print with this indent")
    a = p.parse_args(argv)
    try:
        text = sys.stdin.read() if a.input == "-" else open(a.input, encoding="utf-8").read()
        data = json.loads(text)
    except OSError as exc:
        print(f"error: cannot read {a.input}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except json.JSONDecodeError as exc:
        print(f"error: {a.input} is not valid JSON: {exc}", file=sys.stderr)
        return 2
    if a.max_hypotheses < 1:
        print("error: --max-hypotheses must be at least 1", file=sys.stderr)
        return 2
    opts = {"method": a.method, "max_hypotheses": a.max_hypotheses}
    status = 0
    if isinstance(data, list):
        out = [_one(obs, opts)[0] for obs in data]
    else:
        out, err = _one(data, opts)
        if err is not None:
            print(f"error: {err}", file=sys.stderr)
            status = 1
    text = json.dumps(out, indent=a.indent)
    if a.output:
        with open(a.output, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    else:
        sys.stdout.write(text + "\n")
    return status


if __name__ == "__main__":
    sys.exit(main())
