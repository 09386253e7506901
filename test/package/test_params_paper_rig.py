"""The shipped config/paper_rig.yaml matches the one parameter table (params.py) and the contract."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from flexmanip_estimator.params import NODE_NAME, PARAMS_KEY, SPECS, flatten, load_params_file, params_section
from flexmanip_estimator.rig import RigParams

ROOT = Path(__file__).resolve().parents[2]
PAPER_RIG = ROOT / "config" / "paper_rig.yaml"

# The contract's parameter names (docs/interfaces.md, "Parameters") with the paper rig's values.
CONTRACT = {
    "body.mass": 1.377,
    "body.size": [0.171, 0.121, 0.110],
    "body.inertia": [0.0041, 0.0, 0.0, 0.0, 0.0061, 0.0, 0.0, 0.0, 0.0068],
    "body.first_moment": [0.0, 0.0, 0.0],
    "link.length": 0.252,
    "link.diameter": 0.008,
    "link.flexural_rigidity": 6.8e-4,
    "link.mass": 0.0152,
    "contact_point.auto": False,
    "contact_point.position": [0.0, 0.0, 0.307],
    "contact_point.auto_samples": 100,
    "input_ft.pose_in_body": [0.0, 0.0, -0.085, 0.0, 0.0, 0.0, 1.0],
    "markers.arclengths": [0.252, 0.126],
    "gravity": [0.0, 0.0, -9.81],
    "frames.world": "world",
    "frames.body": "body",
    "topics.body_pose": "/flexmanip/body/pose",
    "topics.body_twist": "/flexmanip/body/twist",
    "topics.markers": "/flexmanip/arm/markers",
    "topics.input_wrench": "/flexmanip/input_wrench",
    "topics.estimate": "/flexmanip/contact_wrench/estimate",
    "max_input_age": 0.05,
}


def _section() -> dict:
    doc = yaml.safe_load(PAPER_RIG.read_text(encoding="utf-8"))
    assert list(doc) == [PARAMS_KEY]  # applies under any namespace (a node-name key would not)
    assert list(doc[PARAMS_KEY]) == ["ros__parameters"]
    return flatten(doc[PARAMS_KEY]["ros__parameters"])


def test_every_contract_name_present_with_the_contract_value() -> None:
    flat = _section()
    missing = sorted(set(CONTRACT) - set(flat))
    assert not missing, f"contract parameters missing from paper_rig.yaml: {missing}"
    for name, value in CONTRACT.items():
        assert flat[name] == pytest.approx(value) if not isinstance(value, str | bool) else flat[name] == value, name


def test_no_unknown_names_and_every_value_valid() -> None:
    flat = _section()
    unknown = sorted(set(flat) - set(SPECS))
    assert not unknown, f"paper_rig.yaml has names that params.py does not know: {unknown}"
    for name, value in flat.items():
        SPECS[name].check(value)
    values = load_params_file(PAPER_RIG)  # the loader the replay and the simulator use
    assert values["body.mass"] == 1.377
    rig = RigParams.from_file(PAPER_RIG)
    assert rig.total_mass == pytest.approx(1.377 + 0.0152)


# The shipped rig file improves on the paper's model (its comments say why); the table keeps the
# paper's choices as defaults so that a params file without them reproduces the paper.
IMPROVED = {"link.mode_shape": ("tensioned", "clamped_free"), "link.axial_shortening": ("exact", "second_order")}


def test_paper_model_is_the_default_and_the_shipped_file_improves_on_it() -> None:
    flat = _section()
    for name, (shipped, paper) in IMPROVED.items():
        assert flat[name] == shipped, name
        assert SPECS[name].default == paper, name


def test_table_defaults_are_the_paper_rig() -> None:
    flat = _section()
    for name, value in flat.items():
        if name in IMPROVED:
            continue
        default = SPECS[name].default
        if isinstance(value, str | bool):
            assert value == default, name
        else:
            assert value == pytest.approx(default), name


def test_contract_names_are_in_the_table() -> None:
    assert set(CONTRACT) <= set(SPECS)


@pytest.mark.parametrize("path", [PAPER_RIG, *sorted((ROOT / "bags").glob("*.params.yaml"))],
                         ids=lambda p: p.name)
def test_shipped_params_files_apply_under_any_namespace(path: Path) -> None:
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert list(doc) == [PARAMS_KEY], f"{path.name}: key it '/**:' so that a namespaced node reads it"
    assert params_section(doc, NODE_NAME) is doc[PARAMS_KEY]["ros__parameters"]


def test_loader_accepts_the_node_name_key_too(tmp_path: Path) -> None:
    for key in (NODE_NAME, "/" + NODE_NAME, PARAMS_KEY):
        f = tmp_path / "p.yaml"
        f.write_text(yaml.safe_dump({key: {"ros__parameters": {"body": {"mass": 2.5}}}}))
        assert load_params_file(f)["body.mass"] == 2.5, key
