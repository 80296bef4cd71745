"""Issue 11's reproducers, one test each: the validation layer, strict JSON, atomic writes, the CLI's
unreadable inputs and output paths, the harness's trial store and config checks (no Blender)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from anthropose_addon.estimator import AnthroposeError, ObservationError, estimate, parse_observation
from anthropose_addon.estimator import fileio
from anthropose_addon.estimator.errors import InputError

REPO = Path(__file__).resolve().parents[1]
BASE = {"wt": [100, 100], "lh": [120, 130], "rh": [80, 130], "sp": [100, 20]}


def obs(**kw):
    o = {"landmarks": dict(BASE)}
    o.update(kw)
    return o


def assert_strict_finite(est):
    json.dumps(est, allow_nan=False)  # raises on NaN/inf
    assert fileio.first_non_finite(est) is None


# --- the observation parser -----------------------------------------------------------------
@pytest.mark.parametrize("bad, words", [
    (obs(depth=["LUA"]), "'depth' must be an object"),
    (obs(depth="LUA"), "'depth' must be an object"),
    (obs(depth={"XYZ": "toward"}), "unknown segment 'XYZ' in 'depth'"),
    ({"landmarks": {"wt": [10 ** 400, 1], "lh": [120, 130], "rh": [80, 130]}}, "too large for a number"),
    ({"landmarks": {"wt": [100, 1e300], "lh": [120, 130], "rh": [80, 130], "sp": [100, 20]}}, "pixels from the origin"),
    ({"landmarks": {"wt": [True, False], "lh": [120, 130], "rh": [80, 130]}}, "must be a number"),
    ({"landmarks": {"wt": ["1", 2], "lh": [120, 130], "rh": [80, 130]}}, "must be a number"),
    ({"landmarks": {"wt": [float("inf"), 2], "lh": [120, 130], "rh": [80, 130]}}, "not a finite number"),
    ({"landmarks": {"wt": [100, 100], "lh": [100.5, 100.5], "rh": [100.2, 101]}}, "span only"),
    (obs(image={"width": float("inf"), "height": 10}), "image width is not a finite"),
    (obs(image={"width": True, "height": 10}), "must be a number"),
    (obs(image={"width": 10 ** 400, "height": 10}), "too large"),
    (obs(image={"width": 0, "height": 10}), "image size must be"),
    (obs(image={"width": 640.5, "height": 480}), "whole pixels"),
    (obs(image={"width": 640, "height": 480, "depth": 3}), "unknown key"),
    (obs(image={"width": 640, "height": 480, "focal_px": 0}), "focal length in pixels"),
    (obs(image={"width": 640, "height": 480, "focal_px": "50mm"}), "must be a number"),
    (obs(image={"width": 640, "height": 480, "focal_px": float("nan")}), "not a finite"),
    (obs(click_sd_px=0), "'click_sd_px' must be how far a click may be off its site"),
    (obs(click_sd_px=-2.0), "'click_sd_px' must be how far"),
    (obs(click_sd_px=float("nan")), "'click_sd_px' must be how far"),
    (obs(click_sd_px=True), "'click_sd_px' must be how far"),
    (obs(click_sd_px="3px"), "'click_sd_px' must be how far"),
    (obs(click_sd_px=1e6), "0.01 to 10000"),
    (obs(image=[640, 480]), "'image' must be"),
    (obs(parallel="LUA"), "'parallel' must be a list"),
    (obs(parallel=[["LUA"]]), "unknown segment"),
    (obs(population=["ansur2"]), "unknown population"),
    (obs(name=3), "'name' must be a string"),
    (obs(format=7), "format 7 is not supported"),
    ({"format": "anthropose.estimate/1", "landmarks": BASE}, "that is an estimate"),
    ({"landmarks": {}}, "non-empty object"),
    ({"landmarks": {"wt": None, "lh": []}}, "no landmark was given"),
])
def test_bad_observation_is_named(bad, words):
    with pytest.raises(ObservationError) as e:
        parse_observation(bad)
    assert words in str(e.value)


def test_far_coordinates_warn_against_the_image():
    o = parse_observation(obs(image={"width": 200, "height": 200}) | {"landmarks": BASE | {"la": [1e5, -1e5]}})
    assert any("'la'" in w and "far outside the 200x200 image" in w for w in o.warnings)
    assert not parse_observation(obs(image={"width": 200, "height": 200})).warnings


def test_empty_depth_entry_means_free():
    assert parse_observation(obs(depth={"LLA": ""})).depth == {}


def test_unknown_keys_are_named_but_not_all_of_millions():
    with pytest.raises(ObservationError) as e:
        parse_observation(obs(**{f"k{i}": 0 for i in range(1000)}))
    assert "unknown key" in str(e.value) and len(str(e.value)) < 400


# --- options and warm_start ------------------------------------------------------------------
@pytest.mark.parametrize("opts, words", [
    ({"max_iter": "5"}, "max_iter must be an integer"),
    ({"max_iter": True}, "max_iter must be an integer"),
    ({"max_iter": 10 ** 400}, "max_iter must be an integer"),
    ({"warm_iter": 0}, "warm_iter must be an integer from 1"),
    ({"proportion_prior": 10 ** 400}, "proportion_prior must be a number"),
    ({"max_candidates": None}, "max_candidates must be an integer"),
    ({"max_hypotheses": 0}, "max_hypotheses must be an integer from 1"),
    ({"limit_margin_deg": "1"}, "limit_margin_deg must be a number"),
    ({"proportion_prior": "x"}, "proportion_prior must be a number"),
    ({"proportion_prior": float("inf")}, "proportion_prior must be a number"),
    ({"length_sigmas": float("nan")}, "length_sigmas"),
    ({"method": ["paper"]}, "unknown method"),
    ({"warm_start": [1, 2]}, "warm_start must be a hypothesis"),
    ({"colour": 1}, "unknown estimate option"),
])
def test_bad_options_are_named(opts, words):
    with pytest.raises(AnthroposeError) as e:
        estimate(obs(), **opts)
    assert words in str(e.value)


@pytest.fixture(scope="module")
def good():
    o = {"landmarks": {"vx": [500, 100], "sp": [500, 250], "wt": [500, 420], "lh": [540, 480], "rh": [460, 480],
                       "ls": [570, 260], "rs": [430, 260], "le": [590, 380], "re": [410, 380], "lk": [545, 650],
                       "rk": [455, 650], "la": [548, 820], "ra": [452, 820]},
         "parallel": ["LUL", "RUL"], "image": {"width": 1000, "height": 1000}}
    est = estimate(o, max_hypotheses=2)
    return o, est


def test_estimate_is_finite_strict_json(good):
    assert_strict_finite(good[1])


@pytest.mark.parametrize("mutate, words", [
    (lambda h: h["camera"].__setitem__("translation", [1.0, 2.0, 3.0]), "translation"),
    (lambda h: h["camera"].__setitem__("scale", float("inf")), "non-finite"),
    (lambda h: h["camera"].__setitem__("scale", True), "scale must be a number"),
    (lambda h: h["camera"].__setitem__("rotation", [[2, 0, 0], [0, 1, 0], [0, 0, 1]]), "not a rotation"),
    (lambda h: h["angles"].__setitem__("le", [1.0, 2.0, 3.0, 4.0]), "angles of le"),
    (lambda h: h["lengths"].__setitem__("LUA", 10 ** 400), "warm_start"),
    (lambda h: h.pop("camera"), "warm_start"),
])
def test_bad_warm_start_is_named(good, mutate, words):
    h = json.loads(json.dumps(good[1]["hypotheses"][0]))
    mutate(h)
    with pytest.raises(AnthroposeError) as e:
        estimate(good[0], warm_start=h)
    assert words in str(e.value)


def test_non_finite_result_raises_not_returns():
    from anthropose_addon.estimator import api
    with pytest.raises(AnthroposeError, match=r"non-finite number at \$\.hypotheses\[0\]\.cost"):
        api._check_output({"hypotheses": [{"cost": float("nan")}]})


# --- fileio ----------------------------------------------------------------------------------
def test_loads_json_limits():
    assert fileio.loads_json(b"\xef\xbb\xbf{\"a\": 1}") == {"a": 1}   # a BOM is accepted
    with pytest.raises(InputError, match="not UTF-8"):
        fileio.loads_json(b'{"name": "caf\xe9"}')
    with pytest.raises(InputError, match="nested too deep"):
        fileio.loads_json("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputError, match="nested too deep"):
        fileio.loads_json("[" * 40 + "]" * 40)
    with pytest.raises(InputError, match="5000 digits"):
        fileio.loads_json('{"x": ' + "9" * 5000 + "}")
    with pytest.raises(InputError, match="MB"):
        fileio.loads_json(b" " * 101, max_bytes=100)
    with pytest.raises(AnthroposeError, match=r"\$\.a\[1\]"):
        fileio.dumps_strict({"a": [1.0, float("nan")]})


def test_atomic_write_replaces_a_symlink_not_its_target(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    link = tmp_path / "out.json"
    link.symlink_to(victim)
    fileio.atomic_write_text(link, "new")
    assert victim.read_text() == "precious"
    assert not link.is_symlink() and link.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []   # no temporary left


def test_check_writable(tmp_path):
    with pytest.raises(AnthroposeError, match="is a folder"):
        fileio.check_writable(tmp_path)
    with pytest.raises(AnthroposeError, match="does not exist"):
        fileio.check_writable(tmp_path / "missing" / "x.json")
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(AnthroposeError, match="cannot write"):
            fileio.check_writable(ro / "x.json")


# --- the CLI ----------------------------------------------------------------------------------
def cli(*args, stdin=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "anthropose_addon.estimator", *map(str, args)], input=stdin,
                          capture_output=True, cwd=REPO, timeout=timeout)


@pytest.mark.parametrize("content, words", [
    (b'{"name": "caf\xe9", "landmarks": {}}', "not UTF-8"),
    (b"[" * 100_000 + b"]" * 100_000, "nested too deep"),
    (b'{"landmarks": {"wt": [' + b"9" * 5000 + b', 1]}}', "digits"),
    (b"{oops", "not valid JSON"),
])
def test_cli_unreadable_input_exits_2(tmp_path, content, words):
    p = tmp_path / "in.json"
    p.write_bytes(content)
    r = cli(p)
    assert r.returncode == 2, r.stderr
    assert words in r.stderr.decode() and b"Traceback" not in r.stderr


def test_cli_bom_and_bad_observations(tmp_path):
    p = tmp_path / "in.json"
    p.write_bytes(b"\xef\xbb\xbf" + json.dumps(obs(depth=["LUA"])).encode())
    r = cli(p)
    assert r.returncode == 1 and b"'depth' must be an object" in r.stderr and b"internal" not in r.stderr
    p.write_text(json.dumps([obs(depth=["LUA"]), obs(landmarks={"wt": [1e300, 1]})]))
    r = cli(p)
    assert r.returncode == 0
    out = json.loads(r.stdout)
    assert all("error" in o and "internal" not in o["error"] for o in out)


def test_cli_output_checked_before_the_work(tmp_path):
    p = tmp_path / "in.json"
    p.write_text(json.dumps(obs()))
    for target, words in ((tmp_path, "is a folder"), (tmp_path / "no" / "o.json", "does not exist")):
        r = cli(p, "-o", target)
        assert r.returncode == 2 and words in r.stderr.decode() and b"Traceback" not in r.stderr


def test_cli_output_replaces_symlink(tmp_path, good):
    p = tmp_path / "in.json"
    p.write_text(json.dumps(good[0]))
    victim = tmp_path / "victim.json"
    victim.write_text("keep")
    out = tmp_path / "o.json"
    out.symlink_to(victim)
    r = cli(p, "-o", out, "--max-hypotheses", 1)
    assert r.returncode == 0, r.stderr
    assert victim.read_text() == "keep" and json.loads(out.read_text())["format"] == "anthropose.estimate/1"


# --- the trial store -----------------------------------------------------------------------------
def _row(i, ok=True):
    return {"trial": i, "methods": {"paper": {"ok": ok, "solve_ms": 1.0, "error": None}}}


def _store(folder, total=5, resume=True, h="h1"):
    from evaluation.store import TrialStore
    return TrialStore(folder).open(h, {"x": 1}, total=total, methods=["paper"], resume=resume)


def test_store_repairs_a_cut_last_line(tmp_path):
    s = _store(tmp_path)
    s.append(_row(0))
    s.append(_row(1))
    s.close()
    with open(tmp_path / "trials.jsonl", "a") as f:
        f.write('{"trial": 2, "meth')            # a kill mid-line
    s = _store(tmp_path)
    assert s.done() == {0, 1} and any("truncated a cut last line" in m for m in s.messages)
    s.append(_row(2))
    s.close()
    s = _store(tmp_path)
    assert s.done() == {0, 1, 2} and not s.messages      # the next append did not glue onto garbage
    s.close()


def test_store_validates_what_it_reads(tmp_path):
    s = _store(tmp_path)
    s.append(_row(0))
    s.close()
    with open(tmp_path / "trials.jsonl", "a") as f:
        for line in ("null", "[1, 2]", '{"trial": null}', '{"trial": -1}', '{"trial": 7}', '{"trial": 3}',
                     '{"trial": true, "methods": {"paper": {"ok": false}}}', "garbage",
                     json.dumps({"trial": 4, "methods": {"paper": {"ok": True}}})):   # answered without metrics
            f.write(line + "\n")
    s = _store(tmp_path)
    assert s.done() == {0} and [r["trial"] for r in s.rows()] == [0]
    assert any("ignored 9 line(s)" in m for m in s.messages)
    s.close()


def test_store_never_deletes_trials(tmp_path):
    s = _store(tmp_path)
    s.append(_row(0))
    s.close()
    (tmp_path / "run.json").unlink()
    s = _store(tmp_path)
    assert s.done() == set() and any("kept as trials.previous.jsonl" in m for m in s.messages)
    s.close()
    assert (tmp_path / "trials.previous.jsonl").read_text().count("\n") == 1
    s = _store(tmp_path, resume=False)                       # --fresh keeps a second backup
    s.close()
    s = _store(tmp_path, h="h2")                              # a changed config too
    s.close()
    assert (tmp_path / "trials.previous.1.jsonl").exists()
    (tmp_path / "run.json").write_text('{"config_h')         # a cut run.json does not crash
    s = _store(tmp_path)
    s.close()
    assert json.loads((tmp_path / "run.json").read_text())["config_hash"] == "h1"


def test_store_rows_are_strict_json(tmp_path):
    s = _store(tmp_path)
    r = _row(0)
    r["methods"]["paper"]["x"] = float("nan")
    assert s.append(r)["methods"]["paper"]["x"] is None
    s.close()
    json.loads((tmp_path / "trials.jsonl").read_text(), parse_constant=lambda c: pytest.fail(c))


# --- harness config ----------------------------------------------------------------------------
def _cfg(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.mark.parametrize("text, words", [
    ("[observation]\nnoise_px = nan\n", "finite"),
    ("[observation]\nnoise_px = [1.0, inf]\n", "finite"),
    ("[poses]\nrange_scale = nan\n", "finite"),
    ('name = ".."\n', "plain folder name"),
    ('name = "."\n', "plain folder name"),
    ('name = "../x"\n', "plain folder name"),
    ("[estimator]\noptions = {max_iter = \"5\"}\n", "max_iter must be an integer"),
    ("[estimator]\noptions = {method = \"taylor\"}\n", "cannot set"),
])
def test_bad_config_is_named(tmp_path, text, words):
    from evaluation.config import ConfigError, load_config
    with pytest.raises(ConfigError) as e:
        load_config(_cfg(tmp_path, text))
    assert words in str(e.value)


def test_config_not_utf8(tmp_path):
    from evaluation.config import ConfigError, load_config
    p = tmp_path / "c.toml"
    p.write_bytes(b'description = "caf\xe9"\n')
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(p)


def test_harness_cli_rejects_bad_workers(tmp_path):
    p = _cfg(tmp_path, "trials = 1\n")
    r = subprocess.run([sys.executable, "-m", "evaluation", "run", str(p), "--workers", "-3", "--out", str(tmp_path)],
                       capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 2 and "--workers" in r.stderr and "Traceback" not in r.stderr


def test_harness_cli_checks_out_before_the_work(tmp_path):
    p = _cfg(tmp_path, "trials = 1\n")
    f = tmp_path / "afile"
    f.write_text("x")
    for out, words in ((f, "is a file"), (f / "sub", "cannot create")):
        r = subprocess.run([sys.executable, "-m", "evaluation", "run", str(p), "--out", str(out)],
                           capture_output=True, text=True, cwd=REPO, timeout=120)
        assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_click_sd_is_read_kept_and_written_back():
    from anthropose_addon.estimator.formats import observation_to_dict, parse_observation
    o = parse_observation(obs(click_sd_px=4))
    assert o.click_sd_px == 4.0 and observation_to_dict(o)["click_sd_px"] == 4.0
    assert parse_observation(observation_to_dict(o)).click_sd_px == 4.0
    assert parse_observation(obs()).click_sd_px is None and "click_sd_px" not in observation_to_dict(parse_observation(obs()))


def test_a_focal_length_is_read_kept_and_written_back():
    from anthropose_addon.estimator.formats import observation_to_dict, parse_observation
    o = parse_observation(obs(image={"width": 640, "height": 480, "focal_px": 900}))
    assert o.focal_px == 900.0
    assert observation_to_dict(o)["image"] == {"width": 640, "height": 480, "focal_px": 900.0}
    assert parse_observation(obs(image={"width": 640, "height": 480})).focal_px is None
