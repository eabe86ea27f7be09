"""A saved zip of every algorithm is recognised as its own class (sb3_dsr.analysis.runs, whose analyses load it),
and a zip or replay buffer that a model cannot take is refused naming the cause and the fix."""

from __future__ import annotations

import importlib
import json
import zipfile

import pytest

from envs.toy import PixelPointMassEnv
from sb3_dsr.analysis.runs import MODEL_CLASSES, _algo_of_zip
from sb3_dsr.common.persistence import SAVED_BY_KEY


@pytest.mark.parametrize("algo", sorted(MODEL_CLASSES))
def test_a_saved_model_is_recognised_as_its_algorithm(tmp_path, algo):
    module, name, _ = MODEL_CLASSES[algo]
    algorithm = getattr(importlib.import_module(module), name)
    model = algorithm(
        "CnnPolicy",
        PixelPointMassEnv(size=24, episode_steps=10),
        buffer_size=100,
        batch_size=4,
        learning_starts=10,
        policy_kwargs=dict(net_arch=[8], features_dim=4),
        device="cpu",
    )
    model.save(tmp_path / "model.zip")
    assert _algo_of_zip(tmp_path / "model.zip") == algo


def _tiny(algorithm, env=None, **kwargs):
    return algorithm(
        "CnnPolicy",
        env or PixelPointMassEnv(size=24, episode_steps=10),
        buffer_size=100,
        batch_size=4,
        learning_starts=10,
        policy_kwargs=dict(net_arch=[8], features_dim=4),
        device="cpu",
        **kwargs,
    )


def _without_saved_by(path):
    """The zip as sb3-dsr wrote it before it recorded the saving algorithm (the data without that key)."""
    with zipfile.ZipFile(path) as archive:
        files = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(files["data"])
    del data[SAVED_BY_KEY]
    files["data"] = json.dumps(data).encode()
    older = path.with_name("older_" + path.name)
    with zipfile.ZipFile(older, "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    return older


@pytest.mark.parametrize(
    ("saved", "loading", "zoo"), [("DrQ", "DrQDSR", "drq"), ("CURL", "SVEA", "curl"), ("DrQDSR", "DrQ", "drq_dsr")]
)
def test_loading_another_algorithms_zip_names_the_saved_class_and_its_load(tmp_path, saved, loading, zoo):
    import sb3_dsr

    path = tmp_path / f"{saved}.zip"
    _tiny(getattr(sb3_dsr, saved)).save(path)
    for zip_path in (path, _without_saved_by(path)):  # this version's zips and older ones
        with pytest.raises(ValueError) as error:
            getattr(sb3_dsr, loading).load(zip_path, device="cpu")
        message = str(error.value)
        assert f"was saved by {saved}, not {loading}" in message and str(zip_path) in message
        assert f"{saved}.load(path)" in message and f"--algo {zoo}" in message  # the fix
    assert type(getattr(sb3_dsr, saved).load(path, device="cpu")).__name__ == saved  # its own load still works


def test_a_replay_buffer_of_another_env_count_is_refused_naming_the_buffer_and_the_fix(tmp_path):
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_dsr import DrQ

    two = _tiny(DrQ, make_vec_env(lambda: PixelPointMassEnv(size=24, episode_steps=10), n_envs=2))
    two.learn(12)
    two.save_replay_buffer(tmp_path / "buffer.pkl")
    one = _tiny(DrQ)
    own = one.replay_buffer
    with pytest.raises(ValueError) as error:
        one.load_replay_buffer(tmp_path / "buffer.pkl")
    message = str(error.value)
    assert "buffer.pkl" in message and "filled by 2 envs" in message and "steps 1" in message
    assert "n_envs=2" in message and "without loading this buffer" in message  # the fixes
    assert one.replay_buffer is own  # the model keeps its own buffer and can go on
    one.learn(12)
    loaded = _tiny(DrQ, make_vec_env(lambda: PixelPointMassEnv(size=24, episode_steps=10), n_envs=2))
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")  # the same env count: loaded
    assert loaded.replay_buffer.size() == two.replay_buffer.size() > 0
