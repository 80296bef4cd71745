"""``python -m benchmarks`` (``make bench``): run the pytest-benchmark cases, the growth study and the profile;
write ``benchmarks/results.json``, ``benchmarks/growth.png`` and the generated part of ``benchmarks/README.md``.

``BENCH_QUICK=1`` runs every case with few rounds and a 20-observation CLI batch (a smoke run, ~1 minute).
Extra arguments are passed to pytest (e.g. ``-k cold``).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

MARK_BEGIN = "<!-- BEGIN GENERATED (python -m benchmarks) -->"
MARK_END = "<!-- END GENERATED -->"

#: (case, target, unit, kind) kind "max" = median must be <= target; "min" = value must be >= target
#: Issue 14's targets (medians on the 2-core machine).
TARGETS = {
    "cold_all_sites": (0.030, "s", "max"),
    "warm_flip": (0.030, "s", "max"),
    "warm_drag_3px": (0.005, "s", "max"),
    "import": (0.5, "s", "max"),
    "harness_render_off": (600.0, "trials/min", "min"),
    "cli_batch_200": (0.050, "s", "max"),
}


def _cpu_model():
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _machine():
    import numpy
    import scipy
    try:
        import threadpoolctl
        blas = [{k: i.get(k) for k in ("internal_api", "version", "num_threads")}
                for i in threadpoolctl.threadpool_info() if i.get("user_api") == "blas"]
    except Exception:  # noqa: BLE001
        blas = []
    return {"cpu": _cpu_model(), "cores": os.cpu_count(), "system": f"{platform.system()} {platform.release()}",
            "python": platform.python_version(), "numpy": numpy.__version__, "scipy": scipy.__version__,
            "blas": blas}


def _p90(data):
    import numpy as np
    return float(np.percentile(data, 90)) if data else None


def _cases(bj):
    out = {}
    for b in bj["benchmarks"]:
        st, info = b["stats"], dict(b["extra_info"])
        case = info.pop("case", b["name"])
        out[case] = {"test": b["name"], "median_s": st["median"], "p90_s": _p90(st.get("data", [])),
                     "min_s": st["min"], "rounds": st["rounds"], "info": info}
    # derived numbers
    if "import" in out:
        imp = out["import"]
        imp["import_only_s"] = imp["median_s"] - imp["info"]["bare_python_s"]
    return out


def _targets(cases):
    res = []
    for case, (target, unit, kind) in TARGETS.items():
        c = cases.get(case)
        if c is None:
            continue
        if case == "import":
            value = c["import_only_s"]
        elif case == "harness_render_off":
            value = c["info"]["trials_per_min_loop"]
        elif case == "cli_batch_200":
            value = c["info"]["per_observation_ms"] / 1000.0
        else:
            value = c["median_s"]
        met = value <= target if kind == "max" else value >= target
        factor = value / target if kind == "max" else target / value
        res.append({"case": case, "target": target, "unit": unit, "kind": kind, "value": value, "met": bool(met),
                    "factor": factor})
    return res


def _fmt_s(v):
    if v is None:
        return "-"
    return f"{v * 1000:.1f} ms" if v < 10 else f"{v:.1f} s"


LABELS = {
    "cold_all_sites": "cold estimate, all 22 clickable sites (paper's 23 with lc/rc=sp, + vx)",
    "cold_lsp14": "cold estimate, LSP's 14 sites",
    "method_paper": "method paper (22 sites)",
    "method_taylor": "method taylor (22 sites)",
    "method_unconstrained": "method unconstrained (22 sites)",
    "warm_flip": "warm re-solve after flipping LLA",
    "warm_drag_3px": "warm re-solve after a 3 px drag of lw (the full budget: the add-on's release)",
    "warm_drag_live": "the same, a mouse move's live update (the add-on's LIVE_ITER iterations)",
    "import": "`python -c 'import anthropose_addon.estimator'` (whole process)",
    "cli_1": "CLI, 1 observation (whole process)",
}


def _table(res):
    cases = res["cases"]
    lines = ["| case | median | p90 | rounds | notes |", "|---|---:|---:|---:|---|"]
    for case, c in cases.items():
        info = c["info"]
        note = ""
        if case == "import":
            note = (f"bare python {_fmt_s(info['bare_python_s'])}; import alone **{_fmt_s(c['import_only_s'])}**; "
                    f"-X importtime cumulative {_fmt_s(info['importtime_estimator_cum_s'])}")
        elif case.startswith("cli_batch"):
            note = (f"{info['n_observations']} obs, {info['errors']} errors; start-up (1-obs run) "
                    f"{_fmt_s(info['single_run_s'])}; **per observation {info['per_observation_ms']:.0f} ms**")
        elif case.startswith("harness"):
            note = (f"{info['trials']} trials x {len(info['methods'])} methods, {info['rendered']} rendered, "
                    f"{info['workers']} workers; **{info['trials_per_min_loop']:.1f} trials/min** (run loop), "
                    f"{info['trials_per_min_wall']:.1f} incl. process start-up")
        elif case == "warm_flip":
            note = f"flip took (best hypothesis has the forced sign) in {info['flipped']}/{info['of']} observations"
        elif "n_sites" in info:
            note = f"{info['n_sites']} sites"
        lines.append(f"| {LABELS.get(case, case)} | {_fmt_s(c['median_s'])} | {_fmt_s(c['p90_s'])} | "
                     f"{c['rounds']} | {note} |")
    lines += ["", "| target (issue 14) | goal | measured | met? |", "|---|---:|---:|---|"]
    for t in res["targets"]:
        goal = (f"<= {_fmt_s(t['target'])}" if t["unit"] == "s" else f">= {t['target']:.0f} {t['unit']}")
        val = _fmt_s(t["value"]) if t["unit"] == "s" else f"{t['value']:.1f} {t['unit']}"
        verdict = "met" if t["met"] else f"**missed, x{t['factor']:.1f}**"
        if t["met"]:
            verdict += f" ({t['factor']:.2f} of budget)" if t["kind"] == "max" else ""
        lines.append(f"| {t['case']} | {goal} | {val} | {verdict} |")
    return "\n".join(lines)


def _growth_table(rows):
    lines = ["| sites | +site | edges | branching n | 2^n | lanes A | lanes B | lanes total | candidates | "
             "initial_poses | estimate |", "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['n_sites']} | {r['added']} | {r['n_edges']} | {r['n_branching']} | "
                     f"{r['sign_combinations']} | {r['lanes_phase_a']} | {r['lanes_phase_b']} | {r['lanes_total']} | "
                     f"{r['candidates']} | {r['initial_poses_ms']:.0f} ms | {r['estimate_ms']:.0f} ms |")
    return "\n".join(lines)


def _profile_md(p):
    lines = [f"One cold all-sites estimate under cProfile: {p['profiled_s_per_estimate'] * 1000:.0f} ms profiled "
             "(the profiler adds overhead).", "", "| phase | calls | cumulative | % |", "|---|---:|---:|---:|"]
    for ph in p["phases"]:
        lines.append(f"| {ph['phase']} | {ph['ncalls']} | {ph['cumtime_s'] * 1000:.0f} ms | {ph['cumtime_pct']:.0f} % |")
    lines += ["", "Top functions by own time:", "", "| function | calls | own time | % |", "|---|---:|---:|---:|"]
    for t in p["top_tottime"][:12]:
        lines.append(f"| `{t['function']}` | {t['ncalls']} | {t['tottime_s'] * 1000:.1f} ms | {t['tottime_pct']:.1f} % |")
    lines += ["", "Lane trace (every objective evaluation, `Objective._evaluate`; a wrapper, the solver is unchanged):", "",
              "| solve | wall | residuals calls | lane evaluations | residuals time | per call | best rms |",
              "|---|---:|---:|---:|---:|---:|---:|"]
    for name, tr in p["traces"].items():
        lines.append(f"| {name} | {tr['wall_ms']:.0f} ms | {tr['residual_calls']} | {tr['lane_evaluations']} | "
                     f"{tr['residual_ms']:.0f} ms | {tr['residual_ms_per_call']:.2f} ms | {tr['best_rms_px']:.2f} px |")
    lines += ["", "What if the LM loops ran fewer iterations (`max_iter` for step 3 and step 4; all-sites observations):",
              "", "| max_iter | median | best rms px per observation |", "|---:|---:|---|"]
    for w in p["what_if_max_iter"]:
        lines.append(f"| {w['max_iter']} | {w['median_ms']:.0f} ms | {', '.join(map(str, w['best_rms_px']))} |")
    return "\n".join(lines)


def _write_readme(res):
    readme = HERE / "README.md"
    text = readme.read_text() if readme.exists() else f"# Benchmarks\n\n{MARK_BEGIN}\n{MARK_END}\n"
    m = res["machine"]
    gen = [MARK_BEGIN, "",
           f"Measured {res['date']} on **{m['cpu']}, {m['cores']} cores** ({m['system']}); Python {m['python']}, "
           f"numpy {m['numpy']}, scipy {m['scipy']}; BLAS {m['blas']}. Mode: {'QUICK (smoke)' if res['quick'] else 'full'}; "
           f"whole run {res['total_s']:.0f} s.", "",
           "### Cases", "", _table(res), "",
           "### Growth (trial 0 of default.toml, sites added one at a time)", "", _growth_table(res["growth"]), "",
           "![growth](growth.png)", "",
           "### Profile", "", _profile_md(res["profile"]), "", MARK_END]
    if MARK_BEGIN in text and MARK_END in text:
        a, rest = text.split(MARK_BEGIN, 1)
        _, b = rest.split(MARK_END, 1)
        text = a + "\n".join(gen) + b
    else:
        text += "\n" + "\n".join(gen) + "\n"
    readme.write_text(text)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    t0 = time.perf_counter()
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with tempfile.TemporaryDirectory(prefix="anthropose-bench-") as tmp:
        bj_path = Path(tmp) / "pytest-benchmark.json"
        cmd = [sys.executable, "-m", "pytest", str(HERE), "-q", "-p", "no:cacheprovider", "-o", "python_files=bench_*.py",
               "-o", "testpaths=benchmarks", f"--benchmark-json={bj_path}", "--benchmark-columns=median,iqr,rounds",
               "--benchmark-sort=name", *argv]
        print("[bench]", " ".join(cmd), flush=True)
        rc = subprocess.call(cmd, cwd=ROOT, env=env)
        if not bj_path.exists():
            print("[bench] pytest wrote no benchmark data", file=sys.stderr)
            return rc or 1
        bj = json.loads(bj_path.read_text())
    from benchmarks import _inputs, growth, profiling
    print("[bench] growth study", flush=True)
    grows = growth.run()
    growth.plot(grows, HERE / "growth.png")
    print("[bench] profile", flush=True)
    prof = profiling.run()
    import copy
    from anthropose_addon.estimator import estimate
    obs = _inputs.all_sites_observations()[0]
    best = estimate(obs)["hypotheses"][0]
    drag = copy.deepcopy(obs)
    drag["landmarks"]["lw"][0] += 3.0
    flip = copy.deepcopy(obs)
    flip["depth"] = {"LLA": "away" if best["depth"]["LLA"] == "toward" else "toward"}
    prof["traces"] = {"cold (22 sites)": profiling.lane_trace(obs),
                      "warm drag 3 px": profiling.lane_trace(drag, warm_start=best),
                      "warm flip LLA": profiling.lane_trace(flip, warm_start=best)}
    prof["what_if_max_iter"] = profiling.what_if_max_iter()
    cases = _cases(bj)
    res = {"format": "anthropose.bench/1", "date": bj.get("datetime"), "quick": _inputs.QUICK,
           "machine": _machine(), "pytest_benchmark": bj.get("version"), "commit": bj.get("commit_info", {}).get("id"),
           "cases": cases, "targets": _targets(cases), "growth": grows, "profile": prof,
           "total_s": time.perf_counter() - t0}
    (HERE / "results.json").write_text(json.dumps(res, indent=1) + "\n")
    _write_readme(res)
    print(_table(res))
    print(f"[bench] wrote {HERE / 'results.json'}, README.md, growth.png in {res['total_s']:.0f} s", flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
