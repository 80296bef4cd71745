"""Whole-process cases: estimator import time, the JSON CLI on a batch, harness throughput.

Each runs fresh subprocesses with the venv's python from the repository root (what a user or CI would run).
"""

import json
import os
import statistics
import subprocess
import sys
import time

from .conftest import ROOT, rounds

PY = sys.executable
ENV = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS=os.environ.get("OPENBLAS_NUM_THREADS", ""))
ENV = {k: v for k, v in ENV.items() if v != ""}


def _run(args, **kw):
    t0 = time.perf_counter()
    p = subprocess.run([PY, *args], cwd=ROOT, env=ENV, capture_output=True, text=True, **kw)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{args} failed ({p.returncode}): {p.stderr[-2000:]}")
    return dt, p


def test_import_time(benchmark):
    bare = [_run(["-c", "pass"])[0] for _ in range(rounds(7, 3))]
    benchmark.pedantic(lambda: _run(["-c", "import anthropose_addon.estimator"]), rounds=rounds(7, 3),
                       warmup_rounds=1)
    # -X importtime: the biggest cumulative imports (microseconds), for the report
    _, p = _run(["-X", "importtime", "-c", "import anthropose_addon.estimator"])
    rows = []
    for line in p.stderr.splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, rest = line.split(":", 1)
        self_us, cum_us, name = rest.split("|")
        rows.append((int(cum_us), int(self_us), name[1:]))    # nesting shows as leading spaces
    top_level = [r for r in rows if not r[2].startswith(" ")]
    top_level.sort(reverse=True)
    est = [r for r in rows if r[2].strip() == "anthropose_addon.estimator"]
    benchmark.extra_info.update(
        case="import", bare_python_s=statistics.median(bare),
        importtime_estimator_cum_s=(est[0][0] / 1e6 if est else None),
        importtime_top=[{"module": n.strip(), "cumulative_s": c / 1e6, "self_s": s / 1e6}
                        for c, s, n in top_level[:8]])


def _write(path, data):
    path.write_text(json.dumps(data))
    return path


def test_cli_single(benchmark, tmp_path, inputs):
    obs = inputs.batch_observations(1)[0]
    f = _write(tmp_path / "one.json", obs)
    out = tmp_path / "one.out.json"
    benchmark.pedantic(lambda: _run(["-m", "anthropose_addon.estimator", str(f), "-o", str(out)]),
                       rounds=rounds(3, 1), warmup_rounds=0)
    benchmark.extra_info.update(case="cli_1")


def test_cli_batch(benchmark, tmp_path, inputs):
    n = 20 if inputs.QUICK else 200
    batch = inputs.batch_observations(n)
    f = _write(tmp_path / "batch.json", batch)
    one = _write(tmp_path / "one.json", batch[0])
    out = tmp_path / "batch.out.json"
    single = statistics.median(_run(["-m", "anthropose_addon.estimator", str(one), "-o", str(out)])[0]
                               for _ in range(rounds(3, 1)))
    benchmark.pedantic(lambda: _run(["-m", "anthropose_addon.estimator", str(f), "-o", str(out)]),
                       rounds=1, warmup_rounds=0)
    total = benchmark.stats.stats.median
    res = json.loads(out.read_text())
    errors = sum(1 for r in res if "error" in r)
    solve = [r["solve_ms"] for r in res if "solve_ms" in r]
    benchmark.extra_info.update(
        case=f"cli_batch_{n}", n_observations=n, errors=errors, single_run_s=single,
        per_observation_ms=1000.0 * (total - single) / (n - 1),
        solve_ms_median=statistics.median(solve) if solve else None)


def _harness_config(tmp_path, images):
    """default.toml with ``[render] images`` set (the harness's own config mechanism)."""
    text = (ROOT / "render_configs" / "default.toml").read_text()
    if images is not None:
        lines = []
        in_render = False
        for line in text.splitlines():
            if line.startswith("["):
                in_render = line.strip() == "[render]"
            if in_render and line.split("=")[0].strip() == "images":
                line = f"images = {images}"
            lines.append(line)
        text = "\n".join(lines) + "\n"
    name = "bench_render_off" if images == 0 else "bench_render_default"
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def _harness(benchmark, tmp_path, images, trials, case):
    cfg = _harness_config(tmp_path, images)
    out = tmp_path / "out"
    benchmark.pedantic(lambda: _run(["-m", "evaluation", "run", str(cfg), "--out", str(out), "--trials", str(trials),
                                     "--fresh"]), rounds=1, warmup_rounds=0)
    res = json.loads((out / "results.json").read_text())
    wall = benchmark.stats.stats.median
    loop = res["elapsed_s"]
    rendered = sum(1 for r in res.get("trials", []) if isinstance(r, dict) and r.get("rendered"))
    benchmark.extra_info.update(
        case=case, trials=trials, images=res["config"]["render"]["images"], rendered=rendered,
        workers=os.cpu_count(), methods=res["config"]["estimator"]["methods"], loop_s=loop,
        trials_per_min_loop=60.0 * trials / loop, trials_per_min_wall=60.0 * trials / wall)


def test_harness_render_off(benchmark, tmp_path, inputs):
    _harness(benchmark, tmp_path, 0, 4 if inputs.QUICK else 16, "harness_render_off")


def test_harness_render_default(benchmark, tmp_path, inputs):
    _harness(benchmark, tmp_path, None, 4 if inputs.QUICK else 12, "harness_render_default")
