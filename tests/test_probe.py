"""A linear probe of the learned latent: does DSR's auxiliary loss make the encoder keep the true state
better than DrQ alone, on backgrounds that training never saw?

The task is ``PixelPointMassEnv`` (24x24, 3 stacked frames, velocity actions; the state is the point's
position) with a random-noise background of the "train" palette, a fresh image at every step. DrQ and DrQDSR
train with the same seed, agent settings and number of gradient updates (1400). Then a ridge regression from
the frozen encoder's latent to the state is fit on random-action episodes of the training distribution and
scored (MSE / state variance) on episodes whose background images no training step saw.

What the investigation behind this test measured (``python benchmarks/probe.py``; docs/readme_probe.md):

* DrQDSR with ``dsr_kwargs={"use_forward": False}`` (DSR's reward and inverse Fourier terms, eq. 11-13, with
  the paper preset's other settings) predicts the state better than DrQ on those unseen backgrounds in 5/5
  seeds (0.149 +- 0.032 against 0.252 +- 0.044). That is the direction asserted here, with seed 0.
* That is faster representation learning, not robustness to a shift. Trained on a fixed pool of 4 images and
  scored on fresh ones, DSR wins 4/5 at 1400 updates and 2/5 at 2900. On the disjoint "test" palette, no DSR
  variant beats DrQ. The test reports the test-palette numbers but does not assert them.
* With the paper preset's forward term (KL summed over the latent dims plus the reconstruction term), DSR's
  gradient in the encoder is 14-22x the critic's for the first 700 updates. The inverse head stays at the
  constant-prediction loss and the probe is far worse than DrQ's (0/5 seeds).

The probe helpers here are shared with ``benchmarks/probe.py``, which repeats the comparison over seeds.
"""

from __future__ import annotations

import copy
import time
from typing import Any

import numpy as np
import pytest
import torch as th

from envs.toy import PixelPointMassEnv
from sb3_dsr import DrQ, DrQDSR
from sb3_dsr.drq_dsr.losses import fourier_loss, sequence_dtft

th.set_num_threads(1)

#: The training environment: a fresh noise image of the "train" palette at every step.
TRAIN_ENV: dict[str, Any] = dict(size=24, background="train")
#: Agent settings shared by DrQ and DrQDSR (fp32 so that the numbers do not depend on the CPU's bf16 support).
AGENT_KWARGS: dict[str, Any] = dict(
    buffer_size=5000,
    batch_size=32,
    learning_starts=100,
    policy_kwargs=dict(net_arch=[128, 128], encoder_kwargs=dict(precision="fp32")),
)
#: The DSR variant that the test compares: the reward and inverse Fourier terms, paper preset otherwise.
DSR_KWARGS: dict[str, Any] = {"use_forward": False}
#: Environment steps; gradient updates = STEPS - learning_starts, the same for both algorithms.
STEPS = 1500
SEED = 0
#: Probe datasets: episodes of uniformly random actions (the same states for every encoder).
PROBE_EPISODES = 40
#: Ridge penalty per sample (the penalty is RIDGE_ALPHA * number of fitting samples).
RIDGE_ALPHA = 1e-3
#: Folds of the cross-validated "refit" probe.
REFIT_FOLDS = 5


def probe_sets(train_env: dict[str, Any] = TRAIN_ENV) -> dict[str, dict[str, Any]]:
    """The probe's datasets as environment keyword arguments.

    ``fit``: the training environment's backgrounds (the probe is fit here); ``seen`` (only when training
    uses a ``background_pool``): other episodes on the pool's images; ``unseen``: fresh images of the
    training palette, which no training step saw; ``test_palette``: fresh images of the disjoint "test"
    palette (colours never seen in training).
    """
    sets = {"fit": dict(train_env)}
    if train_env.get("background_pool") is not None:
        sets["seen"] = dict(train_env)
    sets["unseen"] = {**train_env, "background_pool": None}
    sets["test_palette"] = {**train_env, "background": "test", "background_pool": None}
    return sets


def rollout(env_kwargs: dict[str, Any], n_episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Observations (N, C, H, W) uint8 and true states (N, D) of ``n_episodes`` random-action episodes."""
    env = PixelPointMassEnv(**env_kwargs)
    rng = np.random.default_rng(seed)
    observations, states = [], []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        done = False
        while not done:
            observations.append(obs)
            states.append(env.state)
            obs, _, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, size=2))
            done = terminated or truncated
    return np.stack(observations), np.stack(states)


def make_probe_data(
    train_env: dict[str, Any] = TRAIN_ENV, n_episodes: int = PROBE_EPISODES
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every probe set of ``probe_sets``, each from its own reset seeds (none of them used in training)."""
    return {
        name: rollout(kwargs, n_episodes, seed=100_000 * (index + 1))
        for index, (name, kwargs) in enumerate(probe_sets(train_env).items())
    }


def encode(encoder: th.nn.Module, observations: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """The encoder's latents (N, L) of un-augmented observations, in eval mode and without gradient."""
    was_training = encoder.training
    encoder.train(False)
    try:
        with th.no_grad():
            parts = [
                encoder(th.as_tensor(observations[i : i + batch_size])) for i in range(0, len(observations), batch_size)
            ]
    finally:
        encoder.train(was_training)
    return th.cat(parts).float().numpy().astype(np.float64)


def ridge_fit(z: np.ndarray, y: np.ndarray, alpha: float = RIDGE_ALPHA) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ridge regression y ~ (z - z_mean) W + y_mean with penalty ``alpha * n * |W|^2`` (no penalty on the intercept).

    Returns ``(W, z_mean, y_mean)``.
    """
    if z.ndim != 2 or y.ndim != 2 or len(z) != len(y):
        raise ValueError(f"ridge_fit needs z (N, L) and y (N, D) with the same N, got {z.shape} and {y.shape}")
    z_mean, y_mean = z.mean(0), y.mean(0)
    zc, yc = z - z_mean, y - y_mean
    weights = np.linalg.solve(zc.T @ zc + alpha * len(z) * np.eye(z.shape[1]), zc.T @ yc)
    return weights, z_mean, y_mean


def ridge_predict(fit: tuple[np.ndarray, np.ndarray, np.ndarray], z: np.ndarray) -> np.ndarray:
    weights, z_mean, y_mean = fit
    return (z - z_mean) @ weights + y_mean


def normalised_mse(prediction: np.ndarray, y: np.ndarray) -> float:
    """Mean squared error over samples and state dims divided by the mean per-dim variance of ``y``.

    0 is a perfect probe; 1 is no better than predicting ``y``'s own mean.
    """
    return float(((prediction - y) ** 2).mean() / y.var(0).mean())


def probe_errors(encoder: th.nn.Module, data: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, float]:
    """Normalised MSE of the probe fit on ``data["fit"]``, on every other set; plus ``<set>_refit``: the
    ``REFIT_FOLDS``-fold cross-validated error of a probe fit on that set itself (linear decodability on
    those backgrounds, without the shift from the fitting backgrounds)."""
    latents = {name: (encode(encoder, obs), states) for name, (obs, states) in data.items()}
    fit = ridge_fit(*latents["fit"])
    errors: dict[str, float] = {}
    for name, (z, y) in latents.items():
        if name == "fit":
            continue
        errors[name] = normalised_mse(ridge_predict(fit, z), y)
        folds = np.array_split(np.arange(len(z)), REFIT_FOLDS)
        refit = []
        for k, held_out in enumerate(folds):
            kept = np.concatenate([f for j, f in enumerate(folds) if j != k])
            refit.append(normalised_mse(ridge_predict(ridge_fit(z[kept], y[kept]), z[held_out]), y[held_out]))
        errors[f"{name}_refit"] = float(np.mean(refit))
    return errors


def train(
    dsr_kwargs: dict[str, Any] | str | None,
    seed: int = SEED,
    steps: int = STEPS,
    train_env: dict[str, Any] = TRAIN_ENV,
    use_dsr: bool = True,
) -> tuple[DrQ, th.nn.Module, float]:
    """Train DrQ (``use_dsr=False``) or DrQDSR(``dsr_kwargs``) from ``seed``.

    Returns the model, a copy of its encoder before training (the random-init floor) and the training seconds.
    """
    env = PixelPointMassEnv(**train_env)
    if use_dsr:
        model: DrQ = DrQDSR("CnnPolicy", env, dsr_kwargs=dsr_kwargs, seed=seed, **AGENT_KWARGS)
    else:
        model = DrQ("CnnPolicy", env, seed=seed, **AGENT_KWARGS)
    initial_encoder = copy.deepcopy(model.policy.encoder)
    start = time.perf_counter()
    model.learn(steps)
    return model, initial_encoder, time.perf_counter() - start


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


def _pool_match(frame: np.ndarray, pool: list[np.ndarray]) -> float:
    """The largest fraction of pixels (all 3 channels) that ``frame`` shares with one pool image."""
    return max(float(np.all(frame == image, axis=0).mean()) for image in pool)


def test_probe_sets_hold_the_backgrounds_they_claim():
    assert set(probe_sets()) == {"fit", "unseen", "test_palette"}
    sets = probe_sets({**TRAIN_ENV, "background_pool": 4})
    assert set(sets) == {"fit", "seen", "unseen", "test_palette"}
    pool = PixelPointMassEnv(**sets["fit"])._pool
    assert len(pool) == 4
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
    dsr, _, dsr_seconds = train(DSR_KWARGS)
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


def test_same_number_of_updates(trained):
    assert trained["drq"]._n_updates == trained["dsr"]._n_updates == STEPS - AGENT_KWARGS["learning_starts"]
    assert trained["dsr"].dsr_config.minibatches_per_step == 1  # one critic + DSR minibatch per update, as DrQ
    assert not trained["dsr"].dsr_config.use_forward and trained["dsr"].dsr_config.use_inverse


def test_dsr_inverse_model_learns_the_actions(trained):
    """The mechanism behind the probe's gain: in this budget the inverse Fourier head (eq. 11-12) really
    predicts the DTFT of a_t .. a_{t+T-1} from the latents, well below the best constant prediction."""
    model = trained["dsr"]
    T, k = model.dsr_config.seq_len, model.dsr_config.n_freqs
    windows = model.replay_buffer.sample_windows(512, model.dsr_config.window_length)
    target_amp, target_phase = sequence_dtft(windows.actions[:, :T], k)  # (B, A, k) each
    encoder = model.policy.encoder
    with th.no_grad():
        encoder.train(False)
        z = encoder(windows.observations[:, : T + 1].flatten(0, 1)).view(512, T + 1, -1)
        encoder.train(True)
        pred_amp, pred_phase = model.dsr_heads.inverse(z)
    learned = fourier_loss(pred_amp, pred_phase, target_amp, target_phase, "mse")[0].item()
    # The best constant prediction under MSE is the batch mean: its loss is the targets' variance.
    constant = (target_amp.var(0, unbiased=False).mean() + target_phase.var(0, unbiased=False).mean()).item()
    assert learned < 0.7 * constant, (learned, constant)


def test_both_encoders_learn_the_state(trained):
    errors = trained["errors"]
    # A randomly initialised encoder is the floor: its latent barely predicts the position linearly.
    assert errors["init"]["unseen"] > 0.8, errors["init"]
    for name in ("drq", "dsr"):
        assert errors[name]["unseen"] < 0.5 * errors["init"]["unseen"], (name, errors)


def test_dsr_latent_predicts_state_better_than_drq_on_unseen_backgrounds(trained):
    errors = trained["errors"]
    print(
        "\nlinear probe, normalised MSE (fit on the training backgrounds):",
        {name: {k: round(v, 3) for k, v in e.items()} for name, e in errors.items()},
        "training seconds:",
        {k: round(v, 1) for k, v in trained["seconds"].items()},
    )
    assert errors["dsr"]["unseen"] < errors["drq"]["unseen"], errors
