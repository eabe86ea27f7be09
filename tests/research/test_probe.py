"""The linear probe of sb3_dsr.analysis: ridge on standardised latents, and DSR against DrQ on the toy task.

The protocol (sb3_dsr/analysis/toy_probe.py): ``PixelPointMassEnv`` (24x24, the state is the point's position)
with a fresh "train"-palette noise background at every step; DrQ and DrQDSR train with the same seed and number
of updates; a ridge probe from the frozen, standardised latent to the state is fit on training-distribution
episodes and scored on episodes whose backgrounds no training step saw. ``benchmarks/probe.py`` repeats the
comparison over seeds and variants (docs/algorithms.md has its tables).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th

from envs.toy import PixelPointMassEnv
from sb3_dsr.analysis.linear_probe import (
    background_variance_share,
    cross_fit_error,
    fit_probe,
    latent_std,
    normalised_mse,
    ridge_fit,
    ridge_predict,
)
from sb3_dsr.analysis.toy_probe import (
    AGENT_KWARGS,
    STEPS,
    TRAIN_ENV,
    inverse_loss_against_constant,
    make_probe_data,
    probe_errors,
    probe_sets,
    rollout,
    train,
)

th.set_num_threads(1)


# ---------------------------------------------------------------------------------------------------
# The probe itself
# ---------------------------------------------------------------------------------------------------
def test_ridge_matches_least_squares_on_augmented_system():
    rng = np.random.default_rng(0)
    z, y = rng.normal(size=(300, 12)), rng.normal(size=(300, 3))
    alpha = 0.05
    weights, z_mean, y_mean = ridge_fit(z, y, alpha)
    # Independent computation: ridge = ordinary least squares on [zc; sqrt(alpha n) I] -> [yc; 0].
    zc, yc = z - z.mean(0), y - y.mean(0)
    stacked_z = np.vstack([zc, np.sqrt(alpha * len(z)) * np.eye(12)])
    stacked_y = np.vstack([yc, np.zeros((12, 3))])
    expected = np.linalg.lstsq(stacked_z, stacked_y, rcond=None)[0]
    np.testing.assert_allclose(weights, expected, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ridge_predict((weights, z_mean, y_mean), z_mean[None]), y_mean[None])


def test_probe_error_separates_decodable_from_undecodable_latents():
    rng = np.random.default_rng(1)
    y = rng.uniform(size=(800, 2))
    mixing = rng.normal(size=(2, 20))
    decodable = np.tanh(y @ mixing + 0.01 * rng.normal(size=(800, 20)))  # a nonlinear but monotone code of y
    noise = rng.normal(size=(800, 20))
    good = normalised_mse(ridge_predict(ridge_fit(decodable[:400], y[:400]), decodable[400:]), y[400:])
    bad = normalised_mse(ridge_predict(ridge_fit(noise[:400], y[:400]), noise[400:]), y[400:])
    assert good < 0.05
    assert 0.9 < bad < 1.3  # no information: about the variance, a little worse from fitting noise
    # Predicting the target's own mean scores exactly 1.
    assert normalised_mse(np.broadcast_to(y.mean(0), y.shape), y) == pytest.approx(1.0)


def test_standardised_probe_does_not_depend_on_the_latent_scale():
    """A latent scaled down 1000x holds the same information; the raw ridge penalty would bury it."""
    rng = np.random.default_rng(2)
    y = rng.uniform(size=(600, 2))
    z = np.tanh(y @ rng.normal(size=(2, 10)) + 0.05 * rng.normal(size=(600, 10)))
    errors = [
        normalised_mse(fit_probe(scale * z[:300], y[:300]).predict(scale * z[300:]), y[300:]) for scale in (1, 1e-3)
    ]
    assert errors[0] == pytest.approx(errors[1], rel=1e-6) and errors[0] < 0.05
    raw_small = normalised_mse(ridge_predict(ridge_fit(1e-3 * z[:300], y[:300]), 1e-3 * z[300:]), y[300:])
    assert raw_small > 0.9  # what the unstandardised probe made of the same latent
    assert cross_fit_error(z, y) < 0.05 and cross_fit_error(rng.normal(size=(600, 10)), y) > 0.9
    assert latent_std(np.ones((10, 3))) == 0.0 and latent_std(z) > 0.1


def test_background_variance_share_of_constructed_latents():
    rng = np.random.default_rng(3)
    state_part = rng.normal(size=(20, 1, 6)).repeat(5, axis=1)  # the same for every background of a state
    background_part = rng.normal(size=(20, 5, 6))
    assert background_variance_share(state_part) == pytest.approx(0.0, abs=1e-12)
    assert background_variance_share(background_part) > 0.7  # within-state variance is most of it
    mixed = background_variance_share(state_part + 0.3 * background_part)
    assert 0.02 < mixed < 0.2
    with pytest.raises(ValueError, match="n_backgrounds >= 2"):
        background_variance_share(state_part[:, :1])


def _pool_match(frame: np.ndarray, pool: list[np.ndarray]) -> float:
    """The largest fraction of pixels (all 3 channels) that ``frame`` shares with one pool image."""
    return max(float(np.all(frame == image, axis=0).mean()) for image in pool)


def test_probe_sets_hold_the_backgrounds_they_claim():
    assert set(probe_sets()) == {"fit", "unseen", "other"}
    assert probe_sets("B0")["fit"] == TRAIN_ENV == dict(size=24, background="train")
    assert probe_sets("B0")["other"] == dict(size=24, background="test")
    sets = probe_sets("B1")
    assert set(sets) == {"fit", "seen", "unseen", "other"}
    pool = PixelPointMassEnv(**sets["fit"])._pool
    assert len(pool) == 2
    fit_obs, _ = rollout(sets["fit"], n_episodes=2, seed=5)
    unseen_obs, states = rollout(sets["unseen"], n_episodes=2, seed=5)
    assert unseen_obs.shape == (40, 9, 24, 24) and states.shape == (40, 2)
    # Apart from the goal ring and the point (about 10% of the pixels), a training frame is a pool image;
    # an unseen frame shares almost nothing with any of them.
    assert min(_pool_match(obs[-3:], pool) for obs in fit_obs) > 0.85
    assert max(_pool_match(obs[-3:], pool) for obs in unseen_obs) < 0.15


# ---------------------------------------------------------------------------------------------------
# The environment option the probe relies on
# ---------------------------------------------------------------------------------------------------
def test_background_pool_is_fixed_per_split_and_seed():
    a = PixelPointMassEnv(size=24, background="train", background_pool=3)
    b = PixelPointMassEnv(size=24, background="train", background_pool=3)
    for x, y in zip(a._pool, b._pool, strict=True):
        np.testing.assert_array_equal(x, y)
    other_seed = PixelPointMassEnv(size=24, background="train", background_pool=3, background_pool_seed=1)
    test_split = PixelPointMassEnv(size=24, background="test", background_pool=3)
    assert not np.array_equal(a._pool[0], other_seed._pool[0])
    assert not np.array_equal(a._pool[0], test_split._pool[0])
    # Whatever the reset seed, every background drawn is one of the pool's images, and all of them appear.
    used = set()
    for seed in range(3):
        a.reset(seed=seed)
        for _ in range(20):
            a.step(a.action_space.sample())
            matches = [i for i, image in enumerate(a._pool) if np.array_equal(a._background, image)]
            assert len(matches) == 1
            used.add(matches[0])
    assert used == {0, 1, 2}


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(background_pool=2), "needs a noise background"),
        (dict(background="train", background_pool=0), "int >= 1"),
        (dict(background="train", background_pool=2.0), "int >= 1"),
    ],
)
def test_background_pool_rejects_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PixelPointMassEnv(size=24, **kwargs)


# ---------------------------------------------------------------------------------------------------
# DrQDSR against DrQ
# ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained() -> dict[str, Any]:
    data = make_probe_data()
    drq, initial_encoder, drq_seconds = train(None, use_dsr=False)
    dsr, _, dsr_seconds = train("paper")
    return {
        "drq": drq,
        "dsr": dsr,
        "errors": {
            "init": probe_errors(initial_encoder, data),
            "drq": probe_errors(drq.policy.encoder, data),
            "dsr": probe_errors(dsr.policy.encoder, data),
        },
        "seconds": {"drq": drq_seconds, "dsr": dsr_seconds},
    }


@pytest.mark.slow
def test_same_number_of_updates(trained):
    assert trained["drq"]._n_updates == trained["dsr"]._n_updates == STEPS - AGENT_KWARGS["learning_starts"]
    assert trained["dsr"].dsr_config.minibatches_per_step == 1  # one critic + DSR minibatch per update, as DrQ


@pytest.mark.slow
def test_paper_inverse_model_beats_the_best_constant_prediction(trained):
    """The inverse Fourier head (eq. 11-12) predicts the DTFT of a_t .. a_{t+T-1} from the latents, below the
    loss of the best constant prediction under the same (wrapped-phase) distance."""
    learned, constant = inverse_loss_against_constant(trained["dsr"])
    assert learned < 0.9 * constant, (learned, constant)


@pytest.mark.slow
def test_both_encoders_learn_the_state_and_paper_does_not_collapse(trained):
    errors = trained["errors"]
    # A randomly initialised encoder is the floor: its latent barely predicts the position linearly.
    assert errors["init"]["unseen"] > 0.8, errors["init"]
    for name in ("drq", "dsr"):
        assert errors[name]["unseen"] < 0.6 * errors["init"]["unseen"], (name, errors)
    assert errors["dsr"]["unseen_latent_std"] > 0.5 * errors["drq"]["unseen_latent_std"], errors


@pytest.mark.slow
def test_paper_latent_predicts_state_better_than_drq_on_unseen_backgrounds(trained):
    """5 seeds of benchmarks/probe.py: "paper" 0.060 +- 0.020 against DrQ's 0.207 +- 0.024 (docs/algorithms.md)."""
    errors = trained["errors"]
    print(
        "\nlinear probe, normalised MSE (fit on the training backgrounds):",
        {name: {k: round(v, 3) for k, v in e.items()} for name, e in errors.items()},
        "training seconds:",
        {k: round(v, 1) for k, v in trained["seconds"].items()},
    )
    assert errors["dsr"]["unseen"] < errors["drq"]["unseen"], errors
