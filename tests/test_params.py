"""Parameter files: round trip and validation errors."""

import json

import pytest

import dejax
from dejax import model


def test_roundtrip(tmp_path, params):
    path = tmp_path / "p.json"
    dejax.save_params(params.replace(m=0.025), path)
    assert dejax.load_params(path) == params.replace(m=0.025)


def test_partial_file_keeps_defaults(tmp_path, params):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"m": 0.03}))
    assert dejax.load_params(path) == params.replace(m=0.03)


@pytest.mark.parametrize("content, match", [
    ({"Lb": -0.04}, r"Lb=-0.04 must be > 0"),
    ({"m": 0}, r"m=0.0 must be > 0"),
    ({"E_beam": 0}, r"E_beam=0.0 must be > 0"),
    ({"c_DE": -1}, r"c_DE=-1.0 must be >= 0"),
    ({"a": 0.005, "b": 0.005}, r"a != b is required"),
    ({"mass": 0.02}, r"unknown parameter 'mass'"),
    ({"m": "heavy"}, r"must be a number"),
    ({"m": True}, r"must be a number"),
    ([1, 2], r"JSON object"),
])
def test_bad_values_are_rejected(tmp_path, content, match):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(content))
    with pytest.raises(dejax.ParamsError, match=match):
        dejax.load_params(path)


def test_not_json_and_missing(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{m: 1")
    with pytest.raises(dejax.ParamsError, match="not valid JSON"):
        dejax.load_params(bad)
    with pytest.raises(dejax.ParamsError, match="cannot read"):
        dejax.load_params(tmp_path / "missing.json")


def test_nonfinite_rejected():
    with pytest.raises(dejax.ParamsError, match="not finite"):
        model.Params(m=float("nan"))
