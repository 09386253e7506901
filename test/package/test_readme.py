"""The README (issue 22): at most 150 lines, its tables and template true to their sources, its commands run."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from flexmanip_estimator.params import PARAMS_KEY, SPECS, defaults, flatten, validate
from flexmanip_estimator.validation.record import section_of, with_readme_results

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
VALIDATION = ROOT / "docs" / "validation.md"


def _text() -> str:
    return README.read_text(encoding="utf-8")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["MPLBACKEND"] = "Agg"
    return env


def test_at_most_150_lines() -> None:
    n = len(_text().splitlines())
    assert n <= 150, f"README.md has {n} lines (at most 150: the rest belongs in docs/)"


def test_results_table_is_the_validation_records() -> None:
    text, doc = _text(), VALIDATION.read_text(encoding="utf-8")
    assert with_readme_results(text, doc) == text, "run: python -m flexmanip_estimator.validation.record readme"
    for section in ("heldout", "dev", "bags"):
        body = section_of(doc, section)
        assert re.search(r"Measured at commit `[0-9a-f]{7,}[^`]*` on \d{4}-\d\d-\d\d", body), section


def test_relative_links_exist() -> None:
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", _text()):
        if "://" not in target:
            assert (ROOT / target).exists(), target


def test_params_template_is_valid_and_sets_the_improved_model() -> None:
    block = re.search(r"```yaml\n(.*?)```", _text(), re.S)
    assert block, "no yaml block in the README"
    doc = yaml.safe_load(block.group(1))
    assert list(doc) == [PARAMS_KEY]
    flat = flatten(doc[PARAMS_KEY]["ros__parameters"])
    unknown = sorted(set(flat) - set(SPECS))
    assert not unknown, unknown
    validate({**defaults(), **flat})
    assert flat["link.mode_shape"] == "tensioned" and flat["link.axial_shortening"] == "exact"
    must = ("body.mass", "body.size", "body.inertia", "link.length", "link.flexural_rigidity", "link.mass",
            "contact_point.position", "input_ft.pose_in_body", "markers.arclengths")
    assert set(must) <= set(flat), sorted(set(must) - set(flat))


def test_every_diagnostics_reason_in_the_table_exists() -> None:
    from flexmanip_estimator.estimation.interface import Reason

    section = _text().split("## Troubleshooting", 1)[1].split("\n## ", 1)[0]
    named = set(re.findall(r"^\| `([a-z_]+)`", section, re.M)) | set(re.findall(r", `([a-z_]+)`", section))
    known = {r.value for r in Reason}
    assert named and named <= known | {"cond"}, sorted(named - known)


def test_cli_help_runs() -> None:
    for mod in ("flexmanip_estimator.replay.cli", "flexmanip_estimator.validation",
                "flexmanip_estimator.validation.record"):
        r = subprocess.run([sys.executable, "-m", mod, "--help"], cwd=ROOT, env=_env(), capture_output=True,
                           check=False, text=True, timeout=60)
        assert r.returncode == 0 and "usage" in r.stdout.lower(), (mod, r.stderr[-500:])


@pytest.mark.skipif(not (ROOT / "bags" / "gentle" / "metadata.yaml").is_file(), reason="bundled bags missing")
def test_make_demo_on_an_excerpt(tmp_path: Path) -> None:
    """The Makefile's demo recipe as it stands, on the first 3 s of bags/gentle, outputs into tmp_path."""
    pytest.importorskip("rosbags")
    pytest.importorskip("matplotlib")
    make = (ROOT / "Makefile").read_text(encoding="utf-8")
    recipe = re.search(r"^demo:\n(?:\t.*\n)*?\t(\$\(PY\) -m flexmanip_estimator\.replay\.cli .*)$", make, re.M)
    assert recipe, "no replay command in the Makefile's demo recipe"
    line = (recipe.group(1).replace("$(PY)", shlex.quote(sys.executable)).replace("$(BAG)", "bags/gentle")
            .replace("$(PARAMS)", "config/paper_rig.yaml").replace("out/", f"{tmp_path}/"))
    r = subprocess.run([*shlex.split(line), "--until", "3"], cwd=ROOT, env=_env(), capture_output=True, text=True,
                       check=False, timeout=120)
    assert r.returncode == 0, r.stderr[-1000:]
    assert "truth" in r.stdout and "measured" in r.stdout, r.stdout  # what the README says it prints
    rep = json.loads((tmp_path / "demo.json").read_text())
    assert rep["error_truth"]["z"]["rmse"] < 0.05
    assert (tmp_path / "demo.png").stat().st_size > 10_000
