"""The fuzzers of issue 11, shared by the tests and the measured run.

- :func:`mutated_cases`: a deterministic mutation fuzzer over valid observations (seeded): each case
  is a valid observation of a random person in a random pose with 1-3 mutations (bad numbers, bad
  types, degenerate geometry, absurd magnitudes, bad segments, bad options, ...).
- :func:`json_values` / :func:`near_observations`: hypothesis strategies of arbitrary JSON and of
  observation-shaped JSON.
- :func:`check`: the property: ``estimate`` either returns finite strict JSON or raises an
  :class:`AnthroposeError` with a message; returns the outcome ("ok", "error") or raises AssertionError.

The measured run (figures for the issue's note)::

    .venv/bin/python tests/fuzzing.py --mutations 3000 --json 1000
"""

from __future__ import annotations

import copy
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from anthropose_addon.estimator import AnthroposeError, estimate  # noqa: E402
from anthropose_addon.estimator import kinematics, limits, skeleton as sk  # noqa: E402
from anthropose_addon.estimator.fileio import first_non_finite  # noqa: E402

CLICKABLE = list(sk.CLICKABLE_SITES)
BAD_NUMBERS = [float("nan"), float("inf"), -float("inf"), 1e300, -1e300, 10 ** 400, -(10 ** 30), True, False, None,
               "12", "", [], {}, [1, 2], 1e-300, 0, -5, 1e6, 1e7, 2 ** 63, 5e-324, 0.5]
BAD_VALUES = BAD_NUMBERS + ["LUA", "toward", ["LUA"], {"LUA": "toward"}, {"width": 10}, -1, 3.5]


def _mean_lengths():
    from anthropose_addon.estimator import anthropometry
    m = np.asarray(anthropometry.load_population("ansur2").mean, float)
    return m / sk.model_stature(m)


def valid_observation(rng) -> dict:
    """A random person (population mean +- 5 %) in a random pose within the joint limits, projected."""
    lim = limits.joint_limits()
    L = np.asarray(_mean_lengths(), float) * rng.uniform(0.95, 1.05, len(sk.SEGMENT_NAMES))
    mid, half = 0.5 * (lim.lower + lim.upper), 0.5 * (lim.upper - lim.lower) * 0.4
    th = rng.uniform(mid - half, mid + half)
    a = rng.uniform(-np.pi, np.pi)
    R = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    P = kinematics.forward(L, th, R)
    scale = rng.uniform(100, 2000)
    uv = np.column_stack([scale + scale * P[:, 0], 2 * scale - scale * P[:, 1]])
    keep = [s for s in CLICKABLE if rng.random() < 0.85]
    lm = {s: [round(float(v), 2) for v in uv[sk.site_index(s)]] for s in keep}
    par = [seg for seg in ("LUA", "RUA", "LUL", "RUL", "LLA", "RLA")
           if all(e in lm for e in (sk.segment(seg).proximal, sk.segment(seg).distal)) and rng.random() < 0.3]
    return {"format": "anthropose.observation/1", "landmarks": lm, "parallel": par,
            "image": {"width": int(3 * scale), "height": int(3 * scale)}, "population": "ansur2"}


def _mutate(o: dict, opts: dict, rng):
    """One random mutation of observation ``o`` (in place) or of the options."""
    sites = list(o.get("landmarks", {}) or {}) if isinstance(o.get("landmarks"), dict) else []
    pick = lambda seq: seq[int(rng.integers(len(seq)))]  # noqa: E731
    k = int(rng.integers(24))
    lms = o["landmarks"] if isinstance(o.get("landmarks"), dict) else None
    if k == 0 and lms and sites:      # a bad coordinate
        s = pick(sites)
        if isinstance(lms[s], list) and len(lms[s]) == 2:
            lms[s][int(rng.integers(2))] = pick(BAD_NUMBERS)
    elif k == 1 and lms and sites:    # a bad point
        lms[pick(sites)] = pick(BAD_VALUES + [[1], [1, 2, 3], [None, None], {"x": 1, "y": 2}])
    elif k == 2 and lms:              # an unknown or non-clickable site
        lms[pick(["pv", "lc", "rc", "knee", "", "LUA", "vx "])] = [10.0, 10.0]
    elif k == 3 and lms and sites:    # every click at one pixel
        p = lms[pick(sites)]
        for s in sites:
            lms[s] = copy.copy(p)
    elif k == 4 and lms:              # shrunk to nothing, or blown up, or shifted far away
        f = pick([1e-9, 1e-4, 1e-2, 1e3, 1e5, 1e9])
        for s in sites:
            if isinstance(lms[s], list) and all(isinstance(v, (int, float)) for v in lms[s]):
                lms[s] = [v * f for v in lms[s]]
    elif k == 5 and lms:
        d = pick([1e5, 9e5, 1e7, -1e6])
        for s in sites:
            if isinstance(lms[s], list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in lms[s]):
                lms[s] = [v + d for v in lms[s]]
    elif k == 6 and lms and len(sites) > 1:   # two sites on one pixel
        a, b = pick(sites), pick(sites)
        lms[a] = copy.copy(lms[b])
    elif k == 7 and lms and sites:    # fewer clicks
        for s in sites[: int(rng.integers(len(sites) + 1))]:
            del lms[s]
    elif k == 8:
        o["parallel"] = pick([None, "LUA", [1], [None], ["XYZ"], list(sk.SEGMENT_NAMES), ["LT", "LHP"], {}, [["LUA"]]])
    elif k == 9:
        o["depth"] = pick([["LUA"], "LUA", {"LUA": "up"}, {"XYZ": "toward"}, {"LLA": "toward"}, {"LLA": "away", "RUL": "toward"},
                           {"LLA": None}, {"LLA": ""}, {s: "away" for s in sk.SEGMENT_NAMES}, 7, None])
    elif k == 10:
        o["image"] = pick([None, {"width": 0, "height": 10}, {"width": float("nan"), "height": 10}, {"width": 10 ** 400, "height": 1},
                           {"width": 10, "height": 10}, {"width": True, "height": 10}, [640, 480], {"width": 640}, "640x480",
                           {"width": 1e9, "height": 1e9}, {"width": 640.5, "height": 480}, {"width": 64, "height": 48}])
    elif k == 11:
        o["population"] = pick([None, "", "ansur2-male", "ansur2-female", "martians", 3, ["ansur2"], True])
    elif k == 12:
        o["format"] = pick([None, "anthropose.estimate/1", "anthropose.observation/2", 1, {}])
    elif k == 13:
        o[pick(["colour", "", "meta", "name", "LANDMARKS"])] = pick(BAD_VALUES)
    elif k == 14:
        o["landmarks"] = pick([None, [], {}, "wt", [[1, 2]], {"wt": None}, 3])
    elif k == 15 and lms:             # left/right swapped
        for s in list(sites):
            if s.startswith("l") and "r" + s[1:] in lms:
                lms[s], lms["r" + s[1:]] = lms["r" + s[1:]], lms[s]
    elif k == 16 and lms:             # large noise
        sd = pick([5.0, 50.0, 500.0])
        for s in sites:
            if isinstance(lms[s], list) and all(isinstance(v, float) for v in lms[s]):
                lms[s] = [v + float(rng.normal(0, sd)) for v in lms[s]]
    elif k == 17 and lms and len(sites) > 2:  # clicks on one line
        for i, s in enumerate(sites):
            lms[s] = [100.0 + 7.0 * i, 100.0 + 3.0 * i]
    elif k == 18:
        opts["method"] = pick(["paper", "taylor", "unconstrained", "magic", None, 3])
    elif k == 19:
        opts[pick(["max_hypotheses", "max_candidates", "max_iter"])] = pick([1, 2, 0, -1, 10 ** 9, 10 ** 400, "5", None, True,
                                                                         2.5, 3, float("nan")])
    elif k == 20:
        opts[pick(["length_sigmas", "ratio_sigmas", "limit_margin_deg", "proportion_prior"])] = pick(
            [0.0, 1e-3, 3.0, 1e3, 1e9, float("nan"), float("inf"), -1.0, "1", None, True, 50.0, 10 ** 400])
    elif k == 21:
        opts["warm_start"] = pick([[1, 2], "x", {}, {"camera": {}}, {"lengths": {}}, 0])
    elif k == 22:
        opts[pick(["colour", "seed"])] = 1
    elif k == 23:
        return "replace"
    return None


def mutated_cases(n: int, seed: int = 11):
    """``n`` (observation, options) pairs: valid observations with 1-3 random mutations, deterministic."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        o = valid_observation(rng)
        opts = {"max_hypotheses": int(rng.integers(1, 4))}
        for _ in range(int(rng.integers(1, 4))):
            try:
                m = _mutate(o, opts, rng)
            except (OverflowError, TypeError):  # arithmetic on an earlier mutation's bad number: skip this one
                m = None
            if m == "replace":
                o = [None, [], 3, "x", [o], True][int(rng.integers(6))]
                break
        yield o, opts


def check(obs, opts=None) -> str:
    """The property: finite strict JSON out, or an AnthroposeError with a message.  Returns "ok"/"error"."""
    try:
        est = estimate(obs, **(opts or {}))
    except AnthroposeError as e:
        assert str(e).strip(), "an AnthroposeError without a message"
        return "error"
    where = first_non_finite(est)
    assert where is None, f"non-finite number at {where}"
    json.dumps(est, allow_nan=False)
    assert est["hypotheses"], "an estimate without hypotheses"
    return "ok"


# --- hypothesis strategies ---------------------------------------------------------------
def json_values():
    from hypothesis import strategies as st
    scalars = (st.none() | st.booleans() | st.integers() | st.integers(min_value=-10 ** 400, max_value=10 ** 400)
               | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8))
    return st.recursive(scalars, lambda ch: st.lists(ch, max_size=5) | st.dictionaries(st.text(max_size=6), ch, max_size=5),
                        max_leaves=20)


def near_observations():
    """Observation-shaped JSON: the known keys with arbitrary or plausible values."""
    from hypothesis import strategies as st
    def mostly(good, bad):  # one_of picks its branches evenly: 4 good to 1 bad keeps many cases valid
        return st.one_of(good, good, good, good, bad)
    coord = st.floats(-2000, 2000, allow_nan=False) | st.integers(-2000, 2000)
    num = mostly(coord, json_values())
    point = mostly(st.lists(coord, min_size=2, max_size=2), st.lists(num, min_size=2, max_size=2) | json_values())
    lms = st.dictionaries(mostly(st.sampled_from(CLICKABLE), st.sampled_from(["pv", "lc", "xx"])), point,
                          min_size=1, max_size=22)
    seg = mostly(st.sampled_from(list(sk.SEGMENT_NAMES)), st.just("XYZ"))
    clean = st.fixed_dictionaries(   # well-typed throughout, arbitrary geometry: reaches the solver
        {"landmarks": st.dictionaries(st.sampled_from(CLICKABLE), st.lists(coord, min_size=2, max_size=2),
                                      min_size=3, max_size=22)},
        optional={"parallel": st.lists(st.sampled_from(list(sk.SEGMENT_NAMES)), max_size=4),
                  "depth": st.dictionaries(st.sampled_from(list(sk.SEGMENT_NAMES)), st.sampled_from(["toward", "away"]),
                                           max_size=3),
                  "image": st.fixed_dictionaries({"width": st.integers(1, 5000), "height": st.integers(1, 5000)}),
                  "population": st.sampled_from(["ansur2", "ansur2-male", "ansur2-female"])})
    return clean | st.fixed_dictionaries(
        {"landmarks": lms},
        optional={"parallel": mostly(st.lists(seg, max_size=4), json_values()),
                  "depth": mostly(st.dictionaries(seg, st.sampled_from(["toward", "away", "", "up"]), max_size=3),
                                  json_values()),
                  "image": mostly(st.fixed_dictionaries({"width": st.integers(1, 5000), "height": st.integers(1, 5000)}),
                                  st.fixed_dictionaries({"width": num, "height": num}) | json_values()),
                  "population": mostly(st.sampled_from(["ansur2", "ansur2-male", "ansur2-female"]), json_values()),
                  "format": mostly(st.just("anthropose.observation/1"), json_values()),
                  "name": mostly(st.text(max_size=10), json_values())})


def main(argv=None) -> int:
    import argparse
    import time
    from hypothesis import HealthCheck, given, settings
    p = argparse.ArgumentParser(description="issue 11's fuzz figures")
    p.add_argument("--mutations", type=int, default=3000)
    p.add_argument("--json", type=int, default=1000)
    a = p.parse_args(argv)
    t0 = time.time()
    counts = {"ok": 0, "error": 0, "failures": []}
    for i, (o, opts) in enumerate(mutated_cases(a.mutations)):  # --mutations 0 skips them
        try:
            counts[check(o, opts)] += 1
        except Exception as e:  # noqa: BLE001 - counted, that is the measurement
            counts["failures"].append((i, f"{type(e).__name__}: {e}"))
        if (i + 1) % 250 == 0:
            print(f"  {i + 1} cases, {len(counts['failures'])} failures, {time.time() - t0:.0f} s", flush=True)
    print(f"mutated API cases: {a.mutations} tried, {counts['ok']} answered (finite strict JSON), "
          f"{counts['error']} AnthroposeError, {len(counts['failures'])} failures "
          f"(uncaught or non-finite) in {time.time() - t0:.0f} s")
    for f in counts["failures"][:20]:
        print("  ", f)
    for name, strat in (("arbitrary JSON", json_values()), ("observation-shaped JSON", near_observations())):
        res = {"ok": 0, "error": 0, "n": 0}
        fails = []

        @settings(max_examples=a.json, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
        @given(strat)
        def run(x):
            res["n"] += 1
            try:
                res[check(x)] += 1
            except Exception as e:  # noqa: BLE001
                fails.append(f"{type(e).__name__}: {e}: {str(x)[:200]}")
        t0 = time.time()
        run()
        print(f"{name}: {res['n']} examples, {res['ok']} answered, {res['error']} AnthroposeError, "
              f"{len(fails)} failures in {time.time() - t0:.0f} s")
        for f in fails[:10]:
            print("  ", f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
