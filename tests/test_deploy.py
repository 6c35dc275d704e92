"""The exported-policy runner: plain data, numpy only, clear errors on bad files."""

import json

import numpy as np
import pytest

from xgo_gym.deploy import FORMAT, ExportedPolicy, PolicyFileError


def tiny_policy(squash: bool = False) -> ExportedPolicy:
    rng = np.random.default_rng(0)
    layers = [(rng.normal(size=(4, 18)), rng.normal(size=4)), (rng.normal(size=(3, 4)), rng.normal(size=3))]
    return ExportedPolicy(
        layers,
        "tanh",
        squash,
        np.zeros(18),
        np.ones(18),
        1e-8,
        10.0,
        -np.ones(3),
        np.ones(3),
        {"env_id": "x"},
    )


def test_forward_pass_is_the_mlp():
    policy = tiny_policy()
    obs = np.linspace(-1, 1, 18)
    (w0, b0), (w1, b1) = policy.layers
    expected = np.clip(w1 @ np.tanh(w0 @ (obs / np.sqrt(1 + 1e-8)) + b0) + b1, -1, 1)
    assert np.allclose(policy(obs), expected, atol=1e-6)


@pytest.mark.parametrize("squash", [False, True])
def test_round_trip_through_json(tmp_path, squash):
    policy = tiny_policy(squash)
    path = tmp_path / "p.json"
    policy.save(path)
    loaded = ExportedPolicy.load(path)
    obs = np.random.default_rng(1).normal(size=18)
    assert np.allclose(loaded(obs), policy(obs), atol=1e-7)
    assert loaded.metadata == {"env_id": "x"}


def test_missing_corrupt_and_foreign_files_are_clear_errors(tmp_path):
    with pytest.raises(PolicyFileError, match="not found"):
        ExportedPolicy.load(tmp_path / "none.json")
    (tmp_path / "zip.json").write_bytes(b"PK\x03\x04 not json")
    with pytest.raises(PolicyFileError, match="is not valid JSON"):
        ExportedPolicy.load(tmp_path / "zip.json")
    (tmp_path / "foreign.json").write_text(json.dumps({"format": "onnx"}))
    with pytest.raises(PolicyFileError, match="not an exported xgo_gym policy"):
        ExportedPolicy.load(tmp_path / "foreign.json")
    data = tiny_policy().to_dict()
    data["layers"][1]["weight"] = [[1.0, 2.0]]
    (tmp_path / "shapes.json").write_text(json.dumps(data))
    with pytest.raises(PolicyFileError, match="inconsistent shapes"):
        ExportedPolicy.load(tmp_path / "shapes.json")
    data = tiny_policy().to_dict()
    del data["obs_mean"]
    with pytest.raises(PolicyFileError, match="malformed"):
        ExportedPolicy.from_dict(data)
    assert tiny_policy().to_dict()["format"] == FORMAT


def test_wrong_observation_shape_is_refused():
    with pytest.raises(ValueError, match="shape"):
        tiny_policy()(np.zeros(5))
