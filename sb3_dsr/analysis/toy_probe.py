"""The toy-task probe protocol: does an encoder keep the true state on backgrounds that training never saw?

The task is ``PixelPointMassEnv`` (24x24, 3 stacked frames) under one of the conditions of
:data:`envs.toy.TOY_CONDITIONS` (B0, the default: a fresh noise image of the "train" palette at every step,
velocity actions, the state is the position; B1-B3 walk toward DistractingDMC: a pool of 2 images, coherent
video clips, then velocity in the state). DrQ and DrQDSR variants (:data:`VARIANTS`) train with the same seed,
agent settings and number of gradient updates; then, on the frozen encoder:

* a ridge probe from the standardised latent to the state is fit on random-action episodes of the training
  distribution and scored (MSE / state variance) on episodes of backgrounds no training step saw: ``unseen``
  (the training distribution) and ``other`` (the other distribution) (:func:`probe_errors`);
* the state-matched measures of the DistractingDMC probe (:mod:`sb3_dsr.analysis.state_matched`): a fixed set of
  states (:func:`state_histories`), each drawn behind a training, an unseen and an other background, and the
  cross-split shift and nearest-neighbour retrieval between the training renders and each of the others
  (:func:`state_matched_measures`);
* the share of the latent's variance that the background explains at a fixed state (:func:`background_share`).

:func:`run_toy` does all of it for one variant, condition and seed; ``tests/research/test_probe.py`` asserts one
comparison; ``benchmarks/probe.py`` and the toy grids (:mod:`sb3_dsr.experiments.toy_grids`) repeat it over
seeds, variants and conditions, with the encoder-gradient share of every loss term (:func:`encoder_gradient_norms`).
"""

from __future__ import annotations

import copy
import time
from typing import Any

import numpy as np
import torch as th

import sb3_dsr.drq_dsr.drq_dsr as drq_dsr_module
from envs.toy import PixelPointMassEnv, toy_condition
from sb3_dsr.analysis.encoding import encode
from sb3_dsr.analysis.linear_probe import (
    background_variance_share,
    cross_fit_error,
    fit_probe,
    latent_std,
    normalised_mse,
    normalised_mse_per_dim,
)
from sb3_dsr.analysis.state_matched import retrieval_rate, shift_score
from sb3_dsr.drq.drq import DrQ
from sb3_dsr.drq_dsr.drq_dsr import DrQDSR
from sb3_dsr.drq_dsr.dtft import sequence_dtft
from sb3_dsr.drq_dsr.losses import fourier_loss

__all__ = [
    "AGENT_KWARGS",
    "BASE_ENV",
    "PROBE_EPISODES",
    "STATE_MATCHED_STATES",
    "STEPS",
    "TRAIN_ENV",
    "VARIANTS",
    "background_share",
    "condition_envs",
    "encode",
    "encoder_gradient_norms",
    "inverse_loss_against_constant",
    "make_probe_data",
    "probe_errors",
    "probe_sets",
    "rollout",
    "run_toy",
    "state_histories",
    "state_matched_latents",
    "state_matched_measures",
    "train",
]

#: Keyword arguments of every probe environment; each condition adds its backgrounds and dynamics.
BASE_ENV: dict[str, Any] = dict(size=24)
#: The training environment of condition B0: a fresh noise image of the "train" palette at every step.
TRAIN_ENV: dict[str, Any] = toy_condition("B0", **BASE_ENV)["train"]
#: Agent settings shared by every variant (fp32 so that the numbers do not depend on the CPU's bf16 support).
AGENT_KWARGS: dict[str, Any] = dict(
    buffer_size=5000,
    batch_size=32,
    learning_starts=100,
    policy_kwargs=dict(net_arch=[128, 128], encoder_kwargs=dict(precision="fp32")),
)
#: Environment steps; gradient updates = STEPS - learning_starts, the same for every algorithm.
STEPS = 1500
#: Probe datasets: episodes of uniformly random actions (the same states for every encoder).
PROBE_EPISODES = 40
#: The fixed state set of the state-matched measures, and the seed it and its backgrounds are drawn from.
STATE_MATCHED_STATES = 256
STATE_SEED = 500_000

#: name -> (label, dsr_kwargs: a preset name, DSRConfig overrides, or None for DrQ).
VARIANTS: dict[str, tuple[str, dict[str, Any] | str | None]] = {
    "drq": ("DrQ", None),
    "paper": ('DrQDSR "paper" (encoder_update="separate")', "paper"),
    "joint": ('"paper", encoder_update="joint"', {"encoder_update": "joint"}),
    "reference": ('DrQDSR "reference" (2 minibatches/step)', "reference"),
    "reference1": ('DrQDSR "reference", 1 minibatch/step', {"preset": "reference", "minibatches_per_step": 1}),
    "no_forward": ('"paper", use_forward=False', {"use_forward": False}),
    "no_inverse": ('"paper", use_inverse=False', {"use_inverse": False}),
    "no_reward": ('"paper", use_reward=False', {"use_reward": False}),
    "kl_mean": ('"paper", kl_reduction="mean"', {"kl_reduction": "mean"}),
    "rec_sample": ('"paper", reconstruction="sample_distance"', {"reconstruction": "sample_distance"}),
    "rec_through": (
        '"paper", reconstruction_gradient="state_model_and_encoder"',
        {"reconstruction_gradient": "state_model_and_encoder"},
    ),
    "phase_raw": ('"paper", phase_distance="raw"', {"phase_distance": "raw"}),
    "std_sigmoid": ('"paper", std "sigmoid", min_std=1e-4', {"std_parameterization": "sigmoid", "min_std": 1e-4}),
    "one_and_seq": ('"paper", forward_objective="one_and_seq"', {"forward_objective": "one_and_seq"}),
    "previous_actor": ('"paper", adaptive_pi_old="previous_actor"', {"adaptive_pi_old": "previous_actor"}),
    "buffer_action": ('"paper", adaptive_pi_old="buffer_action"', {"adaptive_pi_old": "buffer_action"}),
}


def condition_envs(condition: str = "B0") -> dict[str, dict[str, Any]]:
    """The ``train``, ``unseen`` and ``other`` environments of a toy condition, on :data:`BASE_ENV`."""
    return toy_condition(condition, **BASE_ENV)


def probe_sets(condition: str = "B0") -> dict[str, dict[str, Any]]:
    """The probe's datasets as environment keyword arguments.

    ``fit``: the training environment (the probe is fit here); ``seen`` (only when training uses a
    ``background_pool``): other episodes on the pool's images; ``unseen``: backgrounds of the training
    distribution that no training step saw; ``other``: the other distribution (the test palette, or the
    test footage clips).
    """
    envs = condition_envs(condition)
    sets = {"fit": envs["train"]}
    if envs["train"].get("background_pool") is not None:
        sets["seen"] = envs["train"]
    sets["unseen"] = envs["unseen"]
    sets["other"] = envs["other"]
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
    condition: str = "B0", n_episodes: int = PROBE_EPISODES
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every probe set of :func:`probe_sets`, each from its own reset seeds (none of them used in training)."""
    return {
        name: rollout(kwargs, n_episodes, seed=100_000 * (index + 1))
        for index, (name, kwargs) in enumerate(probe_sets(condition).items())
    }


def probe_errors(encoder: th.nn.Module, data: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, float]:
    """Errors of the probe fit on ``data["fit"]``, on every other set: ``<set>``, the normalised MSE (MSE over
    the state's dimensions / their mean variance); ``<set>_per_dim``, the mean of each dimension's own
    normalised MSE (every dimension counts equally, position and velocity alike: the grids' probe error);
    ``<set>_refit``: the cross-fit error of a probe fit on that set itself; ``<set>_latent_std``: the latents'
    mean per-dimension std."""
    latents = {name: (encode(encoder, obs), states) for name, (obs, states) in data.items()}
    probe = fit_probe(*latents["fit"])
    errors: dict[str, float] = {}
    for name, (z, y) in latents.items():
        if name == "fit":
            continue
        prediction = probe.predict(z)
        errors[name] = normalised_mse(prediction, y)
        errors[f"{name}_per_dim"] = float(np.mean(normalised_mse_per_dim(prediction, y)))
        errors[f"{name}_refit"] = cross_fit_error(z, y)
        errors[f"{name}_latent_std"] = latent_std(z)
    return errors


def state_histories(
    condition: str = "B0", n_states: int = STATE_MATCHED_STATES, seed: int = STATE_SEED
) -> tuple[np.ndarray, np.ndarray]:
    """A fixed set of states of the condition's dynamics: the point's positions in each stacked frame
    ``(n_states, frame_stack, 2)`` (oldest first) and the true state at the newest frame ``(n_states, D)``.

    Drawn from random-action episodes (``seed``), so the histories are ones the dynamics produce (with
    "acceleration", consecutive positions carry the velocity); the same for every encoder and background.
    """
    kwargs = {k: v for k, v in condition_envs(condition)["train"].items() if k in ("size", "dynamics")}
    env = PixelPointMassEnv(**kwargs)
    rng = np.random.default_rng(seed)
    histories, states = [], []
    episode = 0
    while len(histories) < 4 * n_states:
        env.reset(seed=seed + episode)
        history = [env.position.copy()] * env.frame_stack
        histories.append(np.stack(history))
        states.append(env.state)
        done = False
        while not done:
            _, _, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, size=2))
            history = [*history[1:], env.position.copy()]
            histories.append(np.stack(history))
            states.append(env.state)
            done = terminated or truncated
        episode += 1
    chosen = np.sort(rng.choice(len(histories), size=n_states, replace=False))
    return np.stack(histories)[chosen], np.stack(states)[chosen]


def _render_histories(env_kwargs: dict[str, Any], histories: np.ndarray, seed: int | tuple[int, ...]) -> np.ndarray:
    """Each history drawn on its own background sequence of ``env_kwargs``'s backgrounds, in row order from
    ``numpy.random.default_rng(seed)``: (N, C, H, W)."""
    env = PixelPointMassEnv(**env_kwargs)
    rng = np.random.default_rng(seed)
    return np.stack(
        [env.render_observation(history, env.background_sequence(env.frame_stack, rng)) for history in histories]
    )


def state_matched_latents(
    encoder: th.nn.Module, condition: str = "B0", histories: np.ndarray | None = None, seed: int = STATE_SEED
) -> dict[str, np.ndarray]:
    """The encoder's latents of the fixed states (:func:`state_histories`) behind a ``train``, an ``unseen``
    and an ``other`` background of the condition: row ``i`` of each is state ``i``."""
    if histories is None:
        histories, _ = state_histories(condition)
    envs = condition_envs(condition)
    return {
        name: encode(encoder, _render_histories(envs[name], histories, (seed, index)))
        for index, name in enumerate(("train", "unseen", "other"))
    }


def state_matched_measures(latents: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Cross-split shift (0 = the background does not move the latent, 1 = the pairing is lost) and retrieval
    (share of renders whose nearest training render is the same state; chance 1 / N) of the training renders
    against the unseen and the other ones (:func:`~sb3_dsr.analysis.state_matched.shift_score`,
    :func:`~sb3_dsr.analysis.state_matched.retrieval_rate`)."""
    return {
        "shift": {f"train_{name}": shift_score(latents["train"], latents[name]) for name in ("unseen", "other")},
        "retrieval": {
            f"{name}_to_train": retrieval_rate(latents[name], latents["train"]) for name in ("unseen", "other")
        },
    }


def background_share(
    encoder: th.nn.Module,
    env_kwargs: dict[str, Any],
    histories: np.ndarray,
    n_backgrounds: int = 8,
    seed: int = 0,
) -> float:
    """Share of the latent's total variance that is within-state variance across backgrounds: every state
    history (``(n, frame_stack, 2)``, e.g. the first rows of :func:`state_histories`) drawn on
    ``n_backgrounds`` independent background sequences of ``env_kwargs``; 0 = the latent ignores the
    background, 1 = it only sees it."""
    observations = _render_histories(env_kwargs, np.repeat(histories, n_backgrounds, axis=0), seed)
    z = encode(encoder, observations).reshape(len(histories), n_backgrounds, -1)
    return background_variance_share(z)


def inverse_loss_against_constant(model: DrQDSR, n_windows: int = 512, grid: int = 64) -> tuple[float, float]:
    """The inverse Fourier head's loss (eq. 12, the model's own distances) on un-augmented replay windows, and the
    loss of the best constant prediction under the same distances (each output's best constant amplitude and
    phase, the phase searched on a grid of ``grid`` angles).

    :return: ``(learned, constant)``.
    """
    config = model.dsr_config
    T, k = config.seq_len, config.n_freqs
    windows = model.replay_buffer.sample_windows(n_windows, config.window_length)
    target_amp, target_phase = sequence_dtft(windows.actions[:, :T], k)  # (B, A, k) each
    encoder = model.policy.encoder
    with th.no_grad():
        encoder.train(False)
        z = encoder(windows.observations[:, : T + 1].flatten(0, 1)).view(n_windows, T + 1, -1)
        encoder.train(True)
        pred_amp, pred_phase = model.dsr_heads.inverse(z)
        learned = fourier_loss(pred_amp, pred_phase, target_amp, target_phase, config.distance, config.phase_distance)[
            0
        ]
        # The best constant per output: amplitude and phase are separate terms, so each is minimised on its own.
        candidates_amp = th.quantile(target_amp, th.linspace(0, 1, grid), dim=0)  # (grid, A, k)
        candidates_phase = th.linspace(-np.pi, np.pi, grid)[:, None, None].expand(grid, *target_phase.shape[1:])
        best_amp = _best_constant(target_amp, candidates_amp, config.distance, "raw")
        best_phase = _best_constant(target_phase, candidates_phase, config.distance, config.phase_distance)
        constant = fourier_loss(
            best_amp.expand_as(target_amp),
            best_phase.expand_as(target_phase),
            target_amp,
            target_phase,
            config.distance,
            config.phase_distance,
        )[0]
    return float(learned.mean()), float(constant.mean())


def _best_constant(targets: th.Tensor, candidates: th.Tensor, kind: str, phase_distance: str) -> th.Tensor:
    """The candidate (per output) with the smallest mean distance to ``targets`` (B, A, k); returns (1, A, k)."""
    from sb3_dsr.drq_dsr.losses import wrap_angle

    diff = candidates[:, None] - targets[None]  # (grid, B, A, k)
    if phase_distance == "wrapped":
        diff = wrap_angle(diff)
    cost = diff.square() if kind == "mse" else th.where(diff.abs() < 1, 0.5 * diff.square(), diff.abs() - 0.5)
    best = cost.mean(dim=1).argmin(dim=0)  # (A, k)
    return th.gather(candidates, 0, best[None])  # (1, A, k)


def train(
    dsr_kwargs: dict[str, Any] | str | None,
    seed: int = 0,
    steps: int = STEPS,
    train_env: dict[str, Any] = TRAIN_ENV,
    use_dsr: bool = True,
    callback: Any = None,
) -> tuple[DrQ, th.nn.Module, float]:
    """Train DrQ (``use_dsr=False``) or DrQDSR(``dsr_kwargs``) from ``seed`` on the toy task ``train_env``
    (e.g. ``condition_envs(name)["train"]``).

    :return: the model, a copy of its encoder before training (the random-init floor) and the training seconds.
    """
    env = PixelPointMassEnv(**train_env)
    if use_dsr:
        model: DrQ = DrQDSR("CnnPolicy", env, dsr_kwargs=dsr_kwargs, seed=seed, **AGENT_KWARGS)
    else:
        model = DrQ("CnnPolicy", env, seed=seed, **AGENT_KWARGS)
    initial_encoder = copy.deepcopy(model.policy.encoder)
    start = time.perf_counter()
    model.learn(steps, callback=callback)
    return model, initial_encoder, time.perf_counter() - start


GRADIENT_TERMS = ("critic", "dsr_total", "reward", "inverse", "forward_kl", "reconstruction")


def encoder_gradient_norms(
    dsr_kwargs: dict[str, Any] | str | None,
    seed: int = 0,
    steps: int = STEPS,
    train_env: dict[str, Any] = TRAIN_ENV,
    every: int = 25,
) -> list[dict[str, float]]:
    """Train a DrQDSR variant and, every ``every`` updates, the L2 norm of each loss term's gradient in the encoder.

    The terms are weighted as in eq. 8 (the KL by its per-window delta). The hooks wrap the step's own
    ``_critic_loss`` and ``compute_loss`` calls, so the batch, augmentations and latents are the step's.
    """
    model = DrQDSR("CnnPolicy", PixelPointMassEnv(**train_env), dsr_kwargs=dsr_kwargs, seed=seed, **AGENT_KWARGS)
    params = list(model.policy.encoder.parameters())
    records: list[dict[str, float]] = []
    last_critic_norm: list[float] = []
    original_critic_loss, original_compute_loss = model._critic_loss, drq_dsr_module.compute_loss

    def gradient_norm(loss: th.Tensor) -> float:
        grads = th.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
        squares = [(g.double() ** 2).sum() for g in grads if g is not None]
        return float(th.sqrt(th.stack(squares).sum())) if squares else 0.0  # 0: no path to the encoder

    def critic_loss(*args: Any, **kwargs: Any) -> th.Tensor:
        loss = original_critic_loss(*args, **kwargs)
        if model._n_updates % every == 0:
            last_critic_norm[:] = [gradient_norm(loss)]
        return loss

    def compute_loss(heads: Any, config: Any, z_window, actions, rewards, delta, q_inputs, mask, gamma):  # noqa: ANN001
        if model._n_updates % every != 0:
            return original_compute_loss(heads, config, z_window, actions, rewards, delta, q_inputs, mask, gamma)
        total, terms = original_compute_loss(
            heads, config, z_window, actions, rewards, delta, q_inputs, mask, gamma, detach_terms=False
        )
        delta_mean = float(th.as_tensor(delta).float().mean())
        weights = {
            "reward": config.reward_weight,
            "inverse": config.inverse_weight,
            "forward_kl": config.forward_weight * delta_mean,
            "reconstruction": config.forward_weight * config.reconstruction_weight,
        }
        parts = {"dsr_total": total, **{key: weight * terms[key] for key, weight in weights.items() if key in terms}}
        record = {"update": float(model._n_updates), "critic": last_critic_norm[0] if last_critic_norm else 0.0}
        for key, value in parts.items():
            record[key] = gradient_norm(value) if value.requires_grad else 0.0
        records.append(record)
        return total, {key: value.detach() for key, value in terms.items()}

    model._critic_loss = critic_loss  # type: ignore[method-assign]
    drq_dsr_module.compute_loss = compute_loss
    try:
        model.learn(steps)
    finally:
        drq_dsr_module.compute_loss = original_compute_loss
    return records


def run_toy(variant: str, condition: str = "B0", seed: int = 0, steps: int = STEPS) -> dict[str, Any]:
    """Train one variant of :data:`VARIANTS` from ``seed`` under a toy condition and measure its encoder.

    :return: the probe errors (:func:`probe_errors`), ``state_matched`` (:func:`state_matched_measures`),
        ``bg_share`` (on the unseen backgrounds), the inverse head against the best constant (DrQDSR with an
        inverse term), the mean training return of the last 20 episodes, milliseconds per update, the number
        of updates, and for DrQ the random-initialisation floor (``init``) of the same measures.
    """
    if variant not in VARIANTS:
        raise ValueError(f"Unknown toy variant {variant!r}: choose one of {tuple(VARIANTS)}")
    dsr_kwargs = VARIANTS[variant][1]
    envs = condition_envs(condition)
    data = make_probe_data(condition)
    histories, _ = state_histories(condition)
    model, initial_encoder, seconds = train(
        dsr_kwargs, seed=seed, steps=steps, train_env=envs["train"], use_dsr=dsr_kwargs is not None
    )

    def measure(encoder: th.nn.Module) -> dict[str, Any]:
        return {
            **probe_errors(encoder, data),
            "state_matched": state_matched_measures(state_matched_latents(encoder, condition, histories)),
            "bg_share": background_share(encoder, envs["unseen"], histories[:64]),
        }

    result: dict[str, Any] = measure(model.policy.encoder)
    if dsr_kwargs is not None and model.dsr_heads.inverse is not None:
        result["inverse"], result["inverse_constant"] = inverse_loss_against_constant(model)
    returns = [info["r"] for info in model.ep_info_buffer]
    result["return"] = float(np.mean(returns[-20:])) if returns else float("nan")
    result["ms_per_update"] = 1000 * seconds / max(model._n_updates, 1)
    result["updates"] = int(model._n_updates)
    if dsr_kwargs is None:  # the random-initialisation floor, once per seed and condition
        result["init"] = measure(initial_encoder)
    return result
