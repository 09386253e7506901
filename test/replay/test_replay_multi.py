"""flexmanip-replay over several bags: --jobs, folders of bags, per-bag --params, error rows, Ctrl-C.

On the first 2 s of the bundled bags (``--until 2``). The several-bag runs are real processes
(``python -m flexmanip_estimator.replay.cli``, as a user runs it); the one-bag runs they are
compared with run in this process.
"""

import contextlib
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rosbags")

from helpers import replay_fixtures as fx

REPO = Path(__file__).resolve().parents[2]
BAGS = REPO / "bags"
GENTLE, VIGOROUS = BAGS / "gentle", BAGS / "vigorous"
UNTIL = ("--until", "2")
TIMING = ("wall_seconds",)  # the only key of a report that may differ between two runs of the same bag

run = fx.run_cli
assert_one_line_error = fx.assert_one_line_error


def params_of(bag: Path) -> Path:
    return BAGS / f"{bag.name}.params.yaml"


def cli(*args, timeout=300):
    """The command as a subprocess (this checkout's package): CompletedProcess."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "flexmanip_estimator.replay.cli", *map(str, args)], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=timeout, check=False)


def single(bag, params, js):
    """A one-bag run in this process, report written to ``js``: (exit code, report, stdout)."""
    from flexmanip_estimator.replay.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        rc = main([str(bag), "--params", str(params), *UNTIL, "--json", str(js)])
    return rc, (json.loads(js.read_text()) if js.exists() else None), out.getvalue()


def strip_timing(rep, drop=()):
    return {k: v for k, v in rep.items() if k not in TIMING and k not in drop}


def assert_same(a, b, where="report"):
    """Same keys, same integers and strings, floats equal to 1e-12 relative.

    Not bit-for-bit: one run in many has been seen to differ from the others in the last
    digit or two (1e-15 relative, OpenBLAS in a loaded machine); a shared Estimator or a
    mixed-up bag or params file differs by far more.
    """
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), (where, list(a), list(b) if isinstance(b, dict) else b)
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), (where, a, b)
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-15), (where, a, b)
    else:
        assert type(a) is type(b) and a == b, (where, a, b)


@pytest.fixture(scope="module")
def singles(tmp_path_factory):
    """gentle and vigorous alone, each with its own params file."""
    d = tmp_path_factory.mktemp("single")
    out = {}
    for bag in (GENTLE, VIGOROUS):
        rc, rep, _ = single(bag, params_of(bag), d / f"{bag.name}.json")
        assert rc == 0
        out[bag.name] = rep
    return out


@pytest.fixture(scope="module")
def multi(tmp_path_factory):
    """gentle + vigorous in one command, --jobs 1 and --jobs 2, a params file per bag, outputs per bag."""
    d = tmp_path_factory.mktemp("multi")
    res = {}
    for jobs in (1, 2):
        js = d / f"jobs{jobs}.json"
        p = cli(GENTLE, VIGOROUS, "--params", params_of(GENTLE), "--params", params_of(VIGOROUS), *UNTIL,
                "--jobs", jobs, "--json", js, "--csv", d / f"csv{jobs}", "--out-bag", d / f"ob{jobs}")
        res[jobs] = {"proc": p, "json": json.loads(js.read_text()) if js.exists() else None, "dir": d}
    return res


@pytest.mark.parametrize("jobs", [1, 2])
def test_several_bags_give_the_rows_of_single_runs(multi, singles, jobs):
    r = multi[jobs]
    p, doc = r["proc"], r["json"]
    assert p.returncode == 0, p.stderr
    assert p.stderr == ""  # no progress lines when stderr is not a TTY
    assert list(doc) == ["bags", "summary"]
    assert [b["bag"] for b in doc["bags"]] == [str(GENTLE), str(VIGOROUS)]
    # each bag with its own params file (in the order of the arguments)
    assert [b["params"] for b in doc["bags"]] == [str(params_of(GENTLE)), str(params_of(VIGOROUS))]
    for row, name in zip(doc["bags"], ("gentle", "vigorous"), strict=True):
        assert_same(strip_timing(row), strip_timing(singles[name]), name)
    # the two bags really are different recordings (a mixed-up row would not pass unnoticed)
    assert doc["bags"][0]["error"]["x"]["rmse"] != doc["bags"][1]["error"]["x"]["rmse"]
    s = doc["summary"]
    assert (s["bags"], s["ok"], s["failed"], s["jobs"], s["exit_code"]) == (2, 2, 0, jobs, 0)
    assert s["inputs"] == sum(b["inputs"] for b in doc["bags"])
    assert [row["status"] for row in s["rows"]] == ["ok", "ok"]
    assert s["rows"][1]["rmse"]["z"] == doc["bags"][1]["error"]["z"]["rmse"]
    # one summary table: a header, a row per bag, a total line
    lines = p.stdout.strip().splitlines()
    assert len(lines) == 4, p.stdout
    assert lines[1].startswith(str(GENTLE)) and lines[2].startswith(str(VIGOROUS))
    assert lines[1].endswith("ok") and f"{singles['gentle']['error']['x']['rmse']:.4f}" in lines[1]


def test_jobs_1_and_jobs_2_agree(multi):
    a, b = multi[1]["json"], multi[2]["json"]
    assert len(a["bags"]) == len(b["bags"]) == 2
    for x, y in zip(a["bags"], b["bags"], strict=True):
        assert_same(strip_timing(x), strip_timing(y), x["bag"])


@pytest.mark.parametrize("jobs", [1, 2])
def test_outputs_are_one_file_per_bag_in_the_named_directory(multi, jobs):
    from rosbags.highlevel import AnyReader

    d = multi[jobs]["dir"]
    reps = {Path(b["bag"]).name: b for b in multi[jobs]["json"]["bags"]}
    assert sorted(p.name for p in (d / f"csv{jobs}").iterdir()) == ["gentle.csv", "vigorous.csv"]
    assert sorted(p.name for p in (d / f"ob{jobs}").iterdir()) == ["gentle", "vigorous"]
    for name, rep in reps.items():
        rows = (d / f"csv{jobs}" / f"{name}.csv").read_text().splitlines()
        assert rows[0].startswith("stamp_ns,") and len(rows) - 1 == rep["estimates"]
        with AnyReader([d / f"ob{jobs}" / name]) as r:  # the estimates and their σ (issue 21), one each
            n = {}
            for c, _, _ in r.messages():
                n[c.topic] = n.get(c.topic, 0) + 1
            assert n == {"/flexmanip/contact_wrench/estimate": rep["estimates"],
                         "/contact_force_estimator/estimate_sigma": rep["estimates"]}
    # the two bags' files are not the same file twice
    g, v = ((d / f"csv{jobs}" / f"{n}.csv").read_text() for n in ("gentle", "vigorous"))
    assert g != v


def test_expand_bags(tmp_path):
    from flexmanip_estimator.replay.cli import expand_bags

    assert expand_bags(BAGS) == [BAGS / "gentle", BAGS / "occluded_noisy", BAGS / "vigorous"]
    assert expand_bags(GENTLE) == [GENTLE]  # a bag folder is a bag, not a folder of files
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "c_run").mkdir()
    (rec / "c_run" / "metadata.yaml").write_text("x")
    (rec / "a.mcap").write_bytes(b"")
    (rec / "b.db3").write_bytes(b"")
    (rec / "notes.txt").write_text("")
    (rec / "empty").mkdir()  # neither a bag nor holding one: not a bag of the folder
    (rec / "c_run" / "inner.mcap").write_bytes(b"")  # inside a bag: part of it
    assert expand_bags(rec) == [rec / "a.mcap", rec / "b.db3", rec / "c_run"]
    # a folder without bags stays itself (the replay says it has no metadata.yaml); so does a missing path
    assert expand_bags(rec / "empty") == [rec / "empty"]
    assert expand_bags(tmp_path / "nope") == [tmp_path / "nope"]
    assert expand_bags(str(rec / "a.mcap")) == [rec / "a.mcap"]


@pytest.fixture(scope="module")
def folder_run(tmp_path_factory):
    """A folder: gentle (a link to it), a bag whose metadata.yaml is garbage, a truncated copy of vigorous."""
    rec = tmp_path_factory.mktemp("folder") / "rec"
    rec.mkdir()
    (rec / "a_gentle").symlink_to(GENTLE, target_is_directory=True)
    (rec / "b_garbage").mkdir()
    (rec / "b_garbage" / "metadata.yaml").write_text("rosbag2_bagfile_information: {{{ [\n")
    trunc = rec / "c_truncated"
    trunc.mkdir()
    shutil.copy(VIGOROUS / "metadata.yaml", trunc / "metadata.yaml")
    data = (VIGOROUS / "vigorous.mcap").read_bytes()
    (trunc / "vigorous.mcap").write_bytes(data[: len(data) // 20])
    (rec / "README.txt").write_text("not a bag")
    js = rec.parent / "out.json"
    p = cli(rec, "--params", params_of(GENTLE), *UNTIL, "--jobs", "2", "--json", js)
    return {"rec": rec, "proc": p, "json": json.loads(js.read_text()) if js.exists() else None}


def test_folder_expands_to_its_bags_and_bad_bags_get_an_error_row(folder_run, singles):
    rec, p, doc = folder_run["rec"], folder_run["proc"], folder_run["json"]
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert [b["bag"] for b in doc["bags"]] == [str(rec / n) for n in ("a_gentle", "b_garbage", "c_truncated")]
    good, garbage, trunc = doc["bags"]
    # the good bag: what it gives alone
    assert_same(strip_timing(good, ("bag",)), strip_timing(singles["gentle"], ("bag",)), "a_gentle")
    for row in (garbage, trunc):
        assert set(row) == {"bag", "params", "failed", "exit_code"}
        assert row["exit_code"] == 2 and "\n" not in row["failed"] and row["bag"] in row["failed"]
    s = doc["summary"]
    assert (s["bags"], s["ok"], s["failed"], s["exit_code"]) == (3, 1, 2, 2)
    assert [r["status"] for r in s["rows"]] == ["ok", f"error: {garbage['failed']}", f"error: {trunc['failed']}"]
    # the table: a row per bag, the bad ones saying why
    lines = p.stdout.strip().splitlines()
    assert len(lines) == 5, p.stdout
    assert lines[1].endswith(" ok")
    assert lines[2].endswith(f"error: {garbage['failed']}") and lines[3].endswith(f"error: {trunc['failed']}")
    # stderr: one line per bad bag
    err = p.stderr.strip().splitlines()
    assert err == [f"flexmanip-replay: error: {garbage['failed']}", f"flexmanip-replay: error: {trunc['failed']}"]


def test_params_count_must_be_one_or_one_per_argument(tmp_path, capsys):
    pg, pv = params_of(GENTLE), params_of(VIGOROUS)
    rc, _, err = run([GENTLE, VIGOROUS, "--params", pg, "--params", pv, "--params", pg], capsys)
    assert_one_line_error(rc, err, "--params", "3", "2")
    rc, _, err = run([GENTLE, VIGOROUS, BAGS / "occluded_noisy", "--params", pg, "--params", pv], capsys)
    assert_one_line_error(rc, err, "--params")
    # counted per argument: a folder of three bags is one argument
    rc, _, err = run([BAGS, "--params", pg, "--params", pv, "--params", pg], capsys)
    assert_one_line_error(rc, err, "--params")
    # one bag, two params files: refused too (the last one used to win silently)
    rc, _, err = run([GENTLE, "--params", pg, "--params", pv], capsys)
    assert_one_line_error(rc, err, "--params")


def test_through_node_and_output_files_refused_with_several_bags(tmp_path, capsys):
    pg = params_of(GENTLE)
    rc, _, err = run([GENTLE, VIGOROUS, "--params", pg, "--through-node"], capsys)
    assert_one_line_error(rc, err, "--through-node")
    f = tmp_path / "plot.png"
    f.write_text("")
    rc, _, err = run([GENTLE, VIGOROUS, "--params", pg, "--plot", f], capsys)
    assert_one_line_error(rc, err, "--plot", "directory")
    rc, _, err = run([GENTLE, VIGOROUS, "--params", pg, "--jobs", "0"], capsys)
    assert_one_line_error(rc, err, "--jobs")


def test_single_bag_json_is_the_contract(singles, tmp_path):
    rep = singles["gentle"]
    assert "bags" not in rep and "summary" not in rep
    assert rep["bag"] == str(GENTLE)
    assert rep["inputs"] == 2000  # 1 kHz F/T, 2 s
    assert 0 < rep["estimates"] <= rep["inputs"]
    assert rep["seconds"] == pytest.approx(2.0)
    for ax in ("x", "y", "z", "norm"):
        assert set(rep["error"][ax]) == {"rmse", "max_abs", "p99_abs"}
        assert 0 < rep["error"][ax]["rmse"] < 0.1
    # a folder holding exactly one bag is a one-bag run: the same report, the plain table
    one = tmp_path / "one"
    one.mkdir()
    (one / "gentle").symlink_to(GENTLE, target_is_directory=True)
    rc, rep1, out = single(one, params_of(GENTLE), tmp_path / "one.json")
    assert rc == 0
    assert rep1["bag"] == str(one / "gentle")
    assert_same(strip_timing(rep1, ("bag",)), strip_timing(rep, ("bag",)))
    assert out.startswith(f"bag {one / 'gentle'} (mcap)") and "RMSE model/naive" in out


def _children(pid):
    try:
        return Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return []


def _running(pid):
    """The process exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc to see the workers")
def test_ctrl_c_exits_130_without_tracebacks():
    """SIGINT to the process group (a terminal's Ctrl-C) while two workers replay whole bags."""
    p = subprocess.Popen([sys.executable, "-m", "flexmanip_estimator.replay.cli", str(GENTLE), str(VIGOROUS),
                          "--params", str(params_of(GENTLE)), "--jobs", "2", "--no-baseline"],
                         cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, process_group=0)  # not a new session (autogroup)
    try:
        deadline = time.monotonic() + 60
        while len(_children(p.pid)) < 2 and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.1)
        workers = _children(p.pid)
        assert len(workers) >= 2, "the workers did not start"
        time.sleep(1.0)  # the workers are replaying
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130, err
    assert err.strip() == "flexmanip-replay: interrupted"
    assert out == ""
    assert not any(_running(w) for w in workers)  # the workers are gone too
