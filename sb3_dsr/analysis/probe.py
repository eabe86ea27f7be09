"""State probe and background-invariance score of a trained model on DistractingDMC.

``python -m sb3_dsr.analysis.probe RUN_DIR_OR_ZIP --env ID [--episodes N] [--out FILE]``

1. Episodes are played on the task with the trained policy (its deterministic action) and with uniform random
   actions, under the training videos and under the unseen test videos (``--episodes`` of each of the four);
   every observation keeps the true dm_control state of its newest frame (:mod:`sb3_dsr.analysis.dmc_states`:
   ``qpos``, ``qvel``, the task quantities and the reward).
2. The frozen encoder (``policy.encoder`` in eval mode) encodes them; ridge probes on standardised latents
   are fit on the training-video episodes and scored on the test-video episodes (``test_transfer``: does the
   state read-out survive new backgrounds?), and cross-fit within the test-video episodes (``test_crossfit``:
   is the state still linearly in the latent at all?) and within the training-video ones (``train_crossfit``).
   Folds hold whole episodes, stratified by action source; the ridge penalty is chosen by cross-validation over
   whole episodes of the fitting set (nested in the cross-fits), or fixed with ``--alpha``. A score is the
   normalised MSE of each target dimension (MSE / that dimension's variance in the scored set; 0 perfect,
   1 = predicting the mean) averaged over the group's dimensions; the transfer score per action source divides
   by the variance of the whole test set.
3. The same for a freshly initialised model of the same class and settings (``init``): the floor.
4. Background invariance: test-video states are drawn again behind several videos of each split and the share
   of latent variance explained by the background at a fixed state is reported (0 = invariant).
5. State-matched measures (the primary ones, the ``state_matched`` section): the task's fixed random-action
   states, the same for every model (:mod:`sb3_dsr.analysis.state_set`), each drawn behind a training video,
   a test video and clean; the transfer probe, the train-to-test shift and the retrieval of both encoders
   (:mod:`sb3_dsr.analysis.state_matched`), and their latents saved with ``latents_out``. Steps 1-4 are secondary.

The result is a JSON file and a Markdown table (also printed). ``docs/evidence.md`` says how to read them.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_dsr.analysis.dmc_states import ANGLE_MODES, TARGET_GROUPS, target_names
from sb3_dsr.analysis.encoding import encode
from sb3_dsr.analysis.invariance import N_BACKGROUNDS, N_STATES, background_set, invariance_score
from sb3_dsr.analysis.linear_probe import (
    RIDGE_ALPHAS,
    cross_fit_predictions,
    fit_probe,
    latent_std,
    normalised_mse_per_dim,
    select_alpha,
)
from sb3_dsr.analysis.rollouts import Rollouts, collect, concatenate
from sb3_dsr.analysis.runs import (
    MODEL_CLASSES,
    MODEL_FILES,
    ModelSpec,
    ProbeInputError,
    check_observation_space,
    fresh_model,
    load_model,
    make_dmc_env,
    parse_env_kwargs,
    resolve_model,
)
from sb3_dsr.analysis.state_matched import TRANSFERS, run_state_matched, save_state_matched_latents
from sb3_dsr.analysis.state_set import clean_env_kwargs, state_set_spec
from sb3_dsr.common.atomic import atomic_path
from sb3_dsr.zoo.provenance import machine_record

__all__ = [
    "EPISODES",
    "FOLDS",
    "METRICS",
    "collect_probe_data",
    "main",
    "probe_encoder",
    "run_probe",
    "to_markdown",
    "write_outputs",
]

#: Episodes per (video split, action source) by default: reacher's random-action episodes barely leave their
#: start, so the number of episodes (distinct starts and targets) matters more than their length.
EPISODES = 10
#: Cross-fit folds (whole episodes per fold).
FOLDS = 5
#: The probe's scores per target group, in table order.
METRICS = ("train_crossfit", "test_transfer", "test_crossfit")
#: Reset seeds of the four episode sets start this far apart (so that no two sets share an episode).
_SEED_STRIDE = 100_000


def _mean(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else None


def probe_encoder(
    encoder: th.nn.Module,
    fit: Rollouts,
    test: Rollouts,
    names: dict[str, list[str]],
    folds: int = FOLDS,
    alpha: float | None = None,
) -> dict[str, Any]:
    """Probe scores of one encoder: per target group, the three :data:`METRICS` (with each dimension's),
    the transfer score per action source, the ridge penalty of the transfer probe, and the latents' mean
    per-dimension std on each split.

    :param encoder: the frozen encoder
    :param fit: training-video samples (the probe is fit on them)
    :param test: test-video samples
    :param names: dimension names per target group (:func:`~sb3_dsr.analysis.dmc_states.target_names`)
    :param folds: cross-fit folds
    :param alpha: a fixed ridge penalty per sample; ``None`` (default): each probe chooses it from
        :data:`~sb3_dsr.analysis.linear_probe.RIDGE_ALPHAS` by cross-validation over whole episodes of the set
        it is fit on (nested inside the cross-fits)
    """
    penalties: float | tuple[float, ...] = RIDGE_ALPHAS if alpha is None else float(alpha)
    z_fit, z_test = encode(encoder, fit.observations), encode(encoder, test.observations)
    groups: dict[str, Any] = {}
    for group in TARGET_GROUPS:
        y_fit, y_test = fit.targets[group], test.targets[group]
        if y_fit.shape[1] == 0:
            continue
        transfer_alpha = (
            select_alpha(z_fit, y_fit, RIDGE_ALPHAS, fit.episode_seeds, folds, fit.sources)
            if alpha is None
            else float(alpha)
        )
        transfer_prediction = fit_probe(z_fit, y_fit, transfer_alpha).predict(z_test)
        per_dim = {
            "train_crossfit": normalised_mse_per_dim(
                cross_fit_predictions(z_fit, y_fit, folds, penalties, fit.episode_seeds, fit.sources), y_fit
            ),
            "test_transfer": normalised_mse_per_dim(transfer_prediction, y_test),
            "test_crossfit": normalised_mse_per_dim(
                cross_fit_predictions(z_test, y_test, folds, penalties, test.episode_seeds, test.sources), y_test
            ),
        }
        # Per action source, each dimension's MSE over the whole test set's variance (a source's own variance
        # can be near 0, e.g. the velocities of a policy that barely moves).
        variance = y_test.var(0)
        by_source = {}
        for source in np.unique(test.sources):
            rows = test.sources == source
            error = ((transfer_prediction[rows] - y_test[rows]) ** 2).mean(0)
            by_source[str(source)] = _mean(np.where(variance > 1e-12, error / np.maximum(variance, 1e-12), np.nan))
        groups[group] = {
            **{metric: _mean(values) for metric, values in per_dim.items()},
            "test_transfer_by_source": by_source,
            "transfer_alpha": transfer_alpha,
            "per_dim": {
                name: {metric: _finite_or_none(per_dim[metric][i]) for metric in METRICS}
                for i, name in enumerate(names[group])
            },
        }
    return {"targets": groups, "latent_std": {"train": latent_std(z_fit), "test": latent_std(z_test)}}


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def collect_probe_data(
    model: Any,
    envs_by_split: dict[str, Any],
    episodes: int,
    seed: int,
    angles: str = "sincos",
    max_steps: int | None = None,
) -> dict[str, Rollouts]:
    """The training-video and test-video samples: ``episodes`` episodes of the model's deterministic policy and
    ``episodes`` of random actions on each split, each set from its own reset seeds."""

    def act(observation: np.ndarray) -> np.ndarray:
        return model.predict(observation, deterministic=True)[0]

    data = {}
    for split_index, split in enumerate(("train", "test")):
        parts = [
            collect(
                envs_by_split[split],
                episodes,
                seed + _SEED_STRIDE * (2 * split_index + source_index),
                act=policy,
                source=source,
                angles=angles,
                max_steps=max_steps,
            )
            for source_index, (source, policy) in enumerate((("policy", act), ("random", None)))
        ]
        data[split] = concatenate(parts)
    return data


def run_probe(
    path: str | Path,
    env_id: str,
    episodes: int = EPISODES,
    which: str = "final",
    algo: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    seed: int = 0,
    n_states: int = N_STATES,
    n_backgrounds: int = N_BACKGROUNDS,
    angles: str = "sincos",
    max_steps: int | None = None,
    alpha: float | None = None,
    device: str = "auto",
    state_matched: bool = True,
    set_episodes: int | None = None,
    set_states: int | None = None,
    latents_out: str | Path | None = None,
) -> dict[str, Any]:
    """Probe and invariance scores of the model at ``path`` on ``env_id`` (see the module docstring).

    :param path: an rl-zoo3 run folder or a model zip
    :param env_id: a DistractingDMC ID (the run's own, if the run records one)
    :param episodes: episodes per (video split, action source)
    :param which: ``"final"`` or ``"best"`` model of a run folder
    :param algo: the algorithm, if neither the run nor the zip tells
    :param env_kwargs: env kwargs over those the run recorded (``videos`` is set by the probe)
    :param seed: seeds the episodes, the invariance sets and, if the run has none, the fresh model
    :param n_states: states of each invariance set
    :param n_backgrounds: backgrounds per state
    :param angles: unlimited hinge angles as ``"sincos"`` or ``"raw"``
    :param max_steps: agent steps per episode (``None``: whole episodes)
    :param alpha: a fixed ridge penalty; ``None``: chosen by cross-validation (see :func:`probe_encoder`)
    :param device: torch device of the models
    :param state_matched: also the state-matched measures on the task's fixed state set (the ``state_matched``
        section, :mod:`sb3_dsr.analysis.state_matched`); a task without a fixed set is refused unless False
    :param set_episodes: episodes of the fixed set (default: the task's :data:`~sb3_dsr.analysis.state_set.STATE_SETS`
        entry; another size is recorded as not the fixed set, as is a ``max_steps``, which cuts its episodes too)
    :param set_states: states per episode of the fixed set (default: the task's)
    :param latents_out: write the trained and init encoders' latents of the fixed set here (an ``.npz``, see
        :func:`~sb3_dsr.analysis.state_matched.save_state_matched_latents`)
    :return: the JSON-ready result
    """
    start = time.perf_counter()
    if episodes < 2:
        raise ProbeInputError(f"--episodes {episodes}: cross-fitting holds out whole episodes, so use at least 2.")
    spec = resolve_model(path, which, algo)
    if spec.env_id is not None and spec.env_id != env_id:
        raise ProbeInputError(
            f"{spec.run_dir} is a run of {spec.env_id}, not of {env_id}: pass --env {spec.env_id} (a model is "
            "probed on the task it was trained on)."
        )
    kwargs = {**spec.env_kwargs, **(env_kwargs or {})}
    kwargs.pop("videos", None)
    model = load_model(spec, device)
    envs_by_split = {split: make_dmc_env(env_id, kwargs, split) for split in ("train", "test")}
    try:
        check_observation_space(model, envs_by_split["train"], spec)
        if envs_by_split["train"].background is None:
            raise ProbeInputError(
                f"{env_id} with env_kwargs={kwargs} shows no background video, so training and test videos are "
                "the same picture: the probe compares them. Probe a model trained with the background on."
            )
        if state_matched:  # refuse a task without a fixed set before any episode is played
            task = envs_by_split["train"].domain, envs_by_split["train"].task_name
            set_spec = state_set_spec(*task, episodes=set_episodes, states_per_episode=set_states)
            envs_by_split["clean"] = make_dmc_env(env_id, clean_env_kwargs(kwargs), "train")
        data = collect_probe_data(model, envs_by_split, episodes, seed, angles, max_steps)
        names = target_names(envs_by_split["test"], angles)
        init = fresh_model(spec, seed=None if model.seed is not None else seed, device=device)
        encoders = {"trained": model.policy.encoder, "init": init.policy.encoder}
        probes = {
            name: probe_encoder(encoder, data["train"], data["test"], names, alpha=alpha)
            for name, encoder in encoders.items()
        }
        invariance: dict[str, dict[str, float]] = {name: {} for name in encoders}
        for split_index, split in enumerate(("test", "train")):
            observations = background_set(
                envs_by_split[split], data["test"], n_states, n_backgrounds, seed=seed + split_index
            )
            for name, encoder in encoders.items():
                invariance[name][f"{split}_videos"] = invariance_score(encoder, observations)
        matched = None
        if state_matched:
            matched, fixed_set, latents = run_state_matched(
                encoders, envs_by_split, names, set_spec, max_steps, angles, alpha
            )
            if latents_out is not None:
                meta = {
                    "env": env_id,
                    "env_kwargs": kwargs,
                    "model": _describe(spec, model),
                    "machine": machine_record(model),  # the encoder's dtype decides the latents' rounding
                }
                save_state_matched_latents(latents_out, fixed_set, latents, names, meta)
                matched["latents_file"] = Path(latents_out).name
    finally:
        for env in envs_by_split.values():
            env.close()
    return {
        "env": env_id,
        "model": _describe(spec, model),
        "env_kwargs": kwargs,
        "settings": {
            "episodes_per_set": episodes,
            "max_steps": max_steps,
            "seed": seed,
            "angles": angles,
            "folds": FOLDS,
            "alpha": "cross-validated" if alpha is None else alpha,
            "alphas": list(RIDGE_ALPHAS) if alpha is None else [alpha],
            "invariance_states": min(n_states, len(data["test"])),
            "invariance_backgrounds": n_backgrounds,
        },
        "samples": {split: len(rollouts) for split, rollouts in data.items()},
        "videos": {split: sorted(set(rollouts.videos.tolist())) for split, rollouts in data.items()},
        "target_names": names,
        "probe": probes,
        "invariance": invariance,
        **({} if matched is None else {"state_matched": matched}),
        "seconds": time.perf_counter() - start,
        "machine": machine_record(model),
    }


def _describe(spec: ModelSpec, model: Any) -> dict[str, Any]:
    return {
        "path": str(spec.zip_path),
        "run_dir": str(spec.run_dir) if spec.run_dir else None,
        "algo": spec.algo,
        "class": type(model).__name__,
        "num_timesteps": int(model.num_timesteps),
        "seed": model.seed,
        "observation_shape": list(model.observation_space.shape),
    }


def _cell(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def to_markdown(result: dict[str, Any]) -> str:
    """The probe and invariance tables of a :func:`run_probe` result."""
    model = result["model"]
    lines = [
        f"**{model['class']}** ({model['algo']}, {model['num_timesteps']} steps) on {result['env']}: "
        f"{result['samples']['train']} training-video and {result['samples']['test']} test-video samples.",
        "",
        "Linear state probe (normalised MSE, mean over the group's dimensions; 0 perfect, 1 = the mean):",
        "",
        "| encoder | target | train cross-fit | test transfer | test cross-fit | transfer, policy | transfer, random |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for encoder, probe in result["probe"].items():
        for group, scores in probe["targets"].items():
            by_source = scores["test_transfer_by_source"]
            cells = [_cell(scores[metric]) for metric in METRICS]
            cells += [_cell(by_source.get("policy")), _cell(by_source.get("random"))]
            lines.append(f"| {encoder} | {group} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Latent std (mean per dimension) and background variance share (0 = the latent ignores the background):",
        "",
        "| encoder | latent std, train videos | latent std, test videos | background share, test videos "
        "| background share, train videos |",
        "|---|---:|---:|---:|---:|",
    ]
    for encoder, probe in result["probe"].items():
        shares = result["invariance"][encoder]
        std = probe["latent_std"]
        lines.append(
            f"| {encoder} | {std['train']:.3f} | {std['test']:.3f} | {_cell(shares.get('test_videos'))} "
            f"| {_cell(shares.get('train_videos'))} |"
        )
    if "state_matched" in result:
        lines += _state_matched_markdown(result["state_matched"])
    return "\n".join(lines) + "\n"


def _state_matched_markdown(section: dict[str, Any]) -> list[str]:
    """The tables of a ``state_matched`` section."""
    described = section["set"]
    fixed = "the task's fixed set" if described["fixed"] else "NOT the task's fixed set (sizes overridden)"
    primary = ", ".join(item["measure"] for item in section["primary"])
    encoders = [key for key in ("trained", "init") if key in section]
    lines = [
        "",
        f"State-matched measures on {described['states']} random-action states of {described['episodes']} episodes, "
        f"the same for every model ({fixed}, fingerprint {described['fingerprint']}), each behind a training video, "
        f"a test video and clean. Primary: {primary}.",
        "",
        "Transfer probe on held-out episodes (normalised MSE; fit render -> scored render):",
        "",
        "| encoder | target | " + " | ".join(name.replace("_to_", " -> ") for name, _, _ in TRANSFERS) + " |",
        "|---|---|" + "---:|" * len(TRANSFERS),
    ]
    for encoder in encoders:
        for group, scores in section[encoder].get("transfer", {}).items():
            cells = [_cell(scores.get(name)) for name, _, _ in TRANSFERS]
            lines.append(f"| {encoder} | {group} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Shift (0 = the render does not move the latent, 1 = a state's renders are no closer than different "
        "states') and retrieval (share of renders whose nearest training-video render is the same state), per model:",
        "",
        "| encoder | shift train-test | shift train-clean | retrieval test -> train | retrieval clean -> train "
        "| chance |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for encoder in encoders:
        shift, retrieval = section[encoder]["shift"], section[encoder]["retrieval"]
        lines.append(
            f"| {encoder} | {_cell(shift['train_test'])} | {_cell(shift.get('train_clean'))} "
            f"| {_cell(retrieval['test_to_train'])} | {_cell(retrieval.get('clean_to_train'))} "
            f"| {_cell(retrieval['chance'])} |"
        )
    return lines


def output_stem(out: str | Path) -> Path:
    """``out`` without a ``.json`` or ``.md`` suffix: the outputs are ``<stem>.json``, ``<stem>.md`` and, by
    default, ``<stem>_state_matched_latents.npz``."""
    out = Path(out)
    return out.with_suffix("") if out.suffix in (".json", ".md") else out


def write_outputs(result: dict[str, Any], out: str | Path) -> list[Path]:
    """Write the result as ``<out>.json`` and ``<out>.md`` (``out`` with or without either suffix), each
    through a temporary file and an atomic rename."""
    stem = output_stem(out)
    written = []
    for suffix, text in ((".json", json.dumps(result, indent=2) + "\n"), (".md", to_markdown(result))):
        target = stem.with_name(stem.name + suffix)
        with atomic_path(target, suffix) as tmp:
            tmp.write_text(text)
        written.append(target)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sb3_dsr.analysis.probe RUN_DIR_OR_ZIP --env ID [--episodes N] [--out FILE]``"""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_dsr.analysis.probe",
        description="Linear state probe and background-invariance score of a trained model on DistractingDMC "
        "(docs/evidence.md).",
    )
    parser.add_argument("path", help="rl-zoo3 run folder (logs/<algo>/<env>_<n>) or a model zip")
    parser.add_argument("--env", required=True, help="DistractingDMC ID, e.g. DistractingDMC-reacher-easy-v0")
    parser.add_argument("--episodes", type=int, default=EPISODES, help="episodes per video split and action source")
    parser.add_argument("--out", help="write OUT.json and OUT.md (suffix optional)")
    parser.add_argument("--model", choices=MODEL_FILES, default="final", help="a run folder's final or best model")
    parser.add_argument("--algo", choices=sorted(MODEL_CLASSES), help="the algorithm, if the run does not say")
    parser.add_argument("--env-kwargs", nargs="+", help="env kwargs over the run's, key:value (e.g. size:64)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episodes and invariance sets")
    parser.add_argument("--states", type=int, default=N_STATES, help="states per invariance set")
    parser.add_argument("--backgrounds", type=int, default=N_BACKGROUNDS, help="backgrounds per state")
    parser.add_argument("--angles", choices=ANGLE_MODES, default="sincos", help="unlimited hinges in qpos")
    parser.add_argument("--max-steps", type=int, help="agent steps per episode (default: whole episodes)")
    parser.add_argument("--alpha", type=float, help="a fixed ridge penalty (default: chosen by cross-validation)")
    parser.add_argument("--device", default="auto", help="torch device")
    parser.add_argument("--no-state-matched", action="store_true", help="skip the fixed state set's measures")
    parser.add_argument("--set-episodes", type=int, help="fixed set: episodes (default: the task's; not the fixed set)")
    parser.add_argument("--set-states", type=int, help="fixed set: states per episode (default: the task's)")
    parser.add_argument(
        "--latents", help="the fixed set's latents .npz (default with --out: OUT_state_matched_latents.npz)"
    )
    args = parser.parse_args(argv)
    latents = args.latents
    if latents is None and args.out and not args.no_state_matched:
        stem = output_stem(args.out)
        latents = stem.with_name(stem.name + "_state_matched_latents.npz")
    try:
        result = run_probe(
            args.path,
            args.env,
            episodes=args.episodes,
            which=args.model,
            algo=args.algo,
            env_kwargs=parse_env_kwargs(args.env_kwargs),
            seed=args.seed,
            n_states=args.states,
            n_backgrounds=args.backgrounds,
            angles=args.angles,
            max_steps=args.max_steps,
            alpha=args.alpha,
            device=args.device,
            state_matched=not args.no_state_matched,
            set_episodes=args.set_episodes,
            set_states=args.set_states,
            latents_out=latents,
        )
    except ProbeInputError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(to_markdown(result), end="")
    if args.out:
        for path in write_outputs(result, args.out):
            print(f"wrote {path}")
    if latents is not None and "state_matched" in result:
        print(f"wrote {latents}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
