"""State-matched representation measures: one encoder's latents of the same states behind different backgrounds.

Every model is measured on the same states (the task's fixed set, :mod:`sb3_dsr.analysis.state_set`), each
drawn behind a training video, behind a test video and clean, so that differences between models are not
differences between the states they happened to visit. Three measures, all on latents only:

* **transfer** (per target group): a ridge read-out fit on the training-video renders of some episodes, scored
  on the test-video renders of the *other* episodes (folds of whole episodes; normalised MSE per dimension,
  averaged: 0 perfect, 1 = predicting the mean). Beside it, with the same folds and penalties,
  ``train_to_train`` (the same read-out on held-out training-video renders: the reference without a video
  change), ``test_to_test`` (a read-out of the test-video renders' own) and ``train_to_clean``. The states
  are the same in every column, so the scored variance is too: ``train_to_test - train_to_train`` is what the
  change of video alone costs the read-out.
* **shift** (per model, not per target group): how far the video moves a state's latent, relative to how far
  apart different states' latents are, on latents standardised per dimension (:func:`shift_score`):
  ``mean_s |z_a(s) - z_b(s)| / mean_{s != s'} |z_a(s) - z_b(s')|``. 0: the render does not move the latent;
  1: a state's two renders are no closer than two different states' renders (the pairing is lost).
* **retrieval** (per model): the share of test-video renders whose nearest training-video render is the same
  state (:func:`retrieval_rate`); 1 for a background-blind encoder, ``1 / N`` by chance.

:data:`PRIMARY` names the primary family (the comparisons between algorithms that are corrected for
multiplicity, Holm, by :mod:`sb3_dsr.experiments.stats`); everything else in a probe's output is secondary.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_dsr.analysis.dmc_states import TARGET_GROUPS
from sb3_dsr.analysis.encoding import encode
from sb3_dsr.analysis.linear_probe import RIDGE_ALPHAS, cross_fit_predictions, latent_std, normalised_mse_per_dim
from sb3_dsr.analysis.state_set import RENDERS, StateSet, StateSetSpec, build_state_set
from sb3_dsr.common.atomic import atomic_path

__all__ = [
    "FOLDS",
    "LATENTS_FORMAT",
    "LATENT_DTYPE",
    "PRIMARY",
    "TRANSFERS",
    "encode_state_set",
    "load_state_matched_latents",
    "measures_from_latents",
    "retrieval_rate",
    "roles",
    "run_state_matched",
    "save_state_matched_latents",
    "shift_score",
    "standardise_together",
    "transfer_scores",
]

#: Folds of whole episodes of the transfer probe.
FOLDS = 5
#: The transfer scores: (name, render the read-out is fit on, render it is scored on).
TRANSFERS = (
    ("train_to_test", "train", "test"),
    ("train_to_train", "train", "train"),
    ("test_to_test", "test", "test"),
    ("train_to_clean", "train", "clean"),
)
#: The primary family: (measure path within an encoder's entry, which direction is better). One comparison of
#: each between an algorithm and the baseline, per task, is corrected for multiplicity together (Holm).
PRIMARY = (
    ("transfer.qpos.train_to_test", "lower"),
    ("transfer.qvel.train_to_test", "lower"),
    ("transfer.task.train_to_test", "lower"),
    ("shift.train_test", "lower"),
    ("retrieval.test_to_train", "higher"),
)
#: The version of the latents file (:func:`save_state_matched_latents`).
LATENTS_FORMAT = 1
#: The dtype of the saved latents, and so of the latents every reported measure is computed from: a
#: recomputation from the file (:func:`load_state_matched_latents`) sees the very numbers the report did.
LATENT_DTYPE = np.float32
#: A latent dimension whose std (pooled over the compared renders) is below this share of the largest one's is
#: left out of distances: standardising it would blow rounding noise up to a full dimension.
_DEAD_DIMENSION = 1e-6


def standardise_together(*latents: np.ndarray) -> list[np.ndarray]:
    """The latents (each (N, L)) standardised per dimension with the mean and std of all of them pooled, so
    that no render is favoured and every dimension counts once; (near-)constant dimensions are dropped."""
    pooled = np.concatenate(latents)
    mean, std = pooled.mean(0), pooled.std(0)
    keep = std > _DEAD_DIMENSION * max(float(std.max()), 1e-300)
    return [(z[:, keep] - mean[keep]) / std[keep] for z in latents]


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) Euclidean distances between the rows of ``a`` and ``b``."""
    return np.sqrt(np.maximum(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1), 0.0))


def _check_pair(z_a: np.ndarray, z_b: np.ndarray, what: str) -> None:
    if z_a.ndim != 2 or z_a.shape != z_b.shape or len(z_a) < 2:
        raise ValueError(f"{what} needs two (N >= 2, L) arrays of the same states, got {z_a.shape} and {z_b.shape}")


def shift_score(z_a: np.ndarray, z_b: np.ndarray) -> float:
    """Cross-render shift: ``mean_s |a(s) - b(s)| / mean_{s != s'} |a(s) - b(s')|`` on :func:`standardise_together`
    latents; row ``s`` of ``z_a`` and ``z_b`` is state ``s`` under two renders (e.g. a training and a test video).

    0 when the render does not move any latent; about 1 when a state's two latents are no closer than two
    different states' (the denominator is the same distance between renders of different states, so the ratio
    does not depend on the latents' scale, and an encoder that sees only the background scores about 1).
    """
    _check_pair(z_a, z_b, "shift_score")
    a, b = standardise_together(z_a, z_b)
    if a.shape[1] == 0:
        return 0.0  # every latent is the same: nothing moves
    distances = _distances(a, b)
    n = len(a)
    same = float(np.trace(distances)) / n
    different = (float(distances.sum()) - n * same) / (n * (n - 1))
    return same / different if different > 0 else 0.0


def retrieval_rate(z_query: np.ndarray, z_gallery: np.ndarray) -> float:
    """Share of the rows of ``z_query`` whose nearest row of ``z_gallery`` (Euclidean, on
    :func:`standardise_together` latents) is the same state (the same row index). A tie between the same state
    and others counts as a random pick among them (credit 1 / number tied), so a constant encoder scores
    ``1 / N``, chance, and a background-blind one 1 unless two states look alike."""
    _check_pair(z_query, z_gallery, "retrieval_rate")
    query, gallery = standardise_together(z_query, z_gallery)
    distances = _distances(query, gallery)
    nearest = distances.min(axis=1, keepdims=True)
    tied = distances <= nearest + 1e-9 * (1.0 + nearest)
    credit = np.diag(tied) / tied.sum(axis=1)
    return float(credit.mean())


def _mean_or_none(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else None


def transfer_scores(
    latents: Mapping[str, np.ndarray],
    targets: Mapping[str, np.ndarray],
    episodes: np.ndarray,
    names: Mapping[str, list[str]],
    folds: int = FOLDS,
    alpha: float | None = None,
) -> dict[str, Any]:
    """The :data:`TRANSFERS` scores per target group: read-outs fit on one render of the kept episodes'
    states, scored on a render of the held-out episodes' states (out-of-fold predictions, pooled).

    :param latents: render -> (N, L) latents of the same N states (renders missing here are skipped)
    :param targets: group -> (N, D) true state targets
    :param episodes: (N,) each state's episode (folds hold whole episodes)
    :param names: group -> a name per target dimension
    :param alpha: a fixed ridge penalty; ``None``: each fold chooses one of
        :data:`~sb3_dsr.analysis.linear_probe.RIDGE_ALPHAS` by cross-validation over the episodes it is fit on
    """
    penalties: float | tuple[float, ...] = RIDGE_ALPHAS if alpha is None else float(alpha)
    groups: dict[str, Any] = {}
    for group in TARGET_GROUPS:
        y = targets.get(group)
        if y is None or y.shape[1] == 0:
            continue
        per_dim = {}
        for name, fit_on, scored_on in TRANSFERS:
            if fit_on in latents and scored_on in latents:
                prediction = cross_fit_predictions(
                    latents[fit_on], y, folds, penalties, episodes, z_scored=latents[scored_on]
                )
                per_dim[name] = normalised_mse_per_dim(prediction, y)
        groups[group] = {
            **{name: _mean_or_none(values) for name, values in per_dim.items()},
            "per_dim": {
                dimension: {name: _finite_or_none(values[i]) for name, values in per_dim.items()}
                for i, dimension in enumerate(names[group])
            },
        }
    return groups


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def measures_from_latents(
    latents: Mapping[str, np.ndarray],
    targets: Mapping[str, np.ndarray] | None,
    episodes: np.ndarray,
    names: Mapping[str, list[str]] | None = None,
    folds: int = FOLDS,
    alpha: float | None = None,
) -> dict[str, Any]:
    """Transfer, shift and retrieval of one encoder from its latents of the same states under several renders.

    :param latents: render (``"train"``, ``"test"``, optionally ``"clean"``) -> (N, L), row ``s`` = state ``s``
    :param targets: group -> (N, D); ``None``: no transfer scores (the targets are unknown)
    :param episodes: (N,) each state's episode
    :return: ``{"transfer": {group: ...}, "shift": {...}, "retrieval": {...}, "latent_std": {render: ...}}``
    """
    if "train" not in latents or "test" not in latents:
        raise ValueError(f"the state-matched measures need the train and test renders, got {sorted(latents)}")
    # In float64 from here: exact from saved float32 latents, so a recomputation from the file gives the same scores.
    latents = {render: np.asarray(z, dtype=np.float64) for render, z in latents.items()}
    lengths = {render: len(z) for render, z in latents.items()}
    if len(set(lengths.values())) != 1 or len(episodes) != lengths["train"]:
        raise ValueError(f"every render needs the same states: {lengths}, {len(episodes)} episode labels")
    shift = {"train_test": shift_score(latents["train"], latents["test"])}
    retrieval = {"test_to_train": retrieval_rate(latents["test"], latents["train"]), "chance": 1.0 / len(episodes)}
    if "clean" in latents:
        shift["train_clean"] = shift_score(latents["train"], latents["clean"])
        shift["test_clean"] = shift_score(latents["test"], latents["clean"])
        retrieval["clean_to_train"] = retrieval_rate(latents["clean"], latents["train"])
    result: dict[str, Any] = {}
    if targets is not None:
        names = names or {group: [f"{group}[{i}]" for i in range(y.shape[1])] for group, y in targets.items()}
        result["transfer"] = transfer_scores(latents, targets, episodes, names, folds, alpha)
    result.update(
        shift=shift,
        retrieval=retrieval,
        latent_std={render: latent_std(z) for render, z in latents.items()},
    )
    return result


def roles(groups: list[str]) -> dict[str, Any]:
    """What is primary among the measures of a probe's ``state_matched`` section (for ``groups`` present)."""
    primary = [
        {"measure": path, "better": better}
        for path, better in PRIMARY
        if not path.startswith("transfer.") or path.split(".")[1] in groups
    ]
    return {
        "primary": primary,
        "multiplicity": "Holm over the primary family, per task, for each algorithm against the baseline "
        "(sb3_dsr.experiments.stats); of the trained encoder only",
        "secondary": "everything else: the other transfer scores and groups, the clean-render shift and "
        "retrieval, the init encoder, and the policy-episode probe and invariance share of this file",
        "per_model": "shift and retrieval are of the whole latent, one number per model, not per target group",
    }


def encode_state_set(encoder: th.nn.Module, state_set: StateSet) -> dict[str, np.ndarray]:
    """The encoder's latents (N, L) of each render of the set, as :data:`LATENT_DTYPE` (the dtype they are saved
    in, so that the measures of a probe and those recomputed from its file start from the same numbers)."""
    return {render: encode(encoder, state_set.observations[render]).astype(LATENT_DTYPE) for render in RENDERS}


def run_state_matched(
    encoders: Mapping[str, th.nn.Module],
    envs: Mapping[str, Any],
    names: Mapping[str, list[str]],
    spec: StateSetSpec | None = None,
    max_steps: int | None = None,
    angles: str = "sincos",
    alpha: float | None = None,
) -> tuple[dict[str, Any], StateSet, dict[str, dict[str, np.ndarray]]]:
    """Build the task's fixed set, encode its three renders with every encoder and measure them.

    :param encoders: label (e.g. ``"trained"``, ``"init"``) -> frozen encoder
    :param envs: ``{"train", "test", "clean"}`` envs of the run's settings
        (:func:`~sb3_dsr.analysis.state_set.state_set_envs`)
    :param names: the target names (:func:`~sb3_dsr.analysis.dmc_states.target_names`)
    :param spec, max_steps, angles: see :func:`~sb3_dsr.analysis.state_set.build_state_set`
    :param alpha: see :func:`transfer_scores`
    :return: ``(section, state_set, latents)``: the JSON-ready ``state_matched`` section of a probe (the set's
        description, :func:`roles`, and :func:`measures_from_latents` per encoder), the set, and the latents
    """
    state_set = build_state_set(dict(envs), spec, max_steps, angles)
    rollouts = state_set.rollouts
    latents = {label: encode_state_set(encoder, state_set) for label, encoder in encoders.items()}
    groups = [group for group in TARGET_GROUPS if rollouts.targets[group].shape[1]]
    section: dict[str, Any] = {"set": state_set.description, **roles(groups)}
    for label, by_render in latents.items():
        section[label] = measures_from_latents(by_render, rollouts.targets, rollouts.episode_seeds, names, alpha=alpha)
    return section, state_set, latents


def save_state_matched_latents(
    path: str | Path,
    state_set: StateSet,
    latents: Mapping[str, Mapping[str, np.ndarray]],
    names: Mapping[str, list[str]],
    meta: Mapping[str, Any] | None = None,
) -> Path:
    """Write the latents of the set under its three renders, with the states' targets and identity, as a
    compressed ``.npz`` (atomically), so that the measures can be recomputed without the model
    (:func:`load_state_matched_latents`, then :func:`measures_from_latents`).

    Arrays: ``<encoder>_z_<render>`` (N, L) float32 per encoder (e.g. ``trained``, ``init``) and render;
    ``target_<group>`` (N, D) float64; ``episode_seeds`` and ``state_steps`` (physics step) (N,); ``frame_qpos``,
    ``frame_qvel`` (N, k, ...) (to draw the states again); ``<split>_video`` (N,) and ``<split>_start`` (N,), each
    state's background. ``meta`` holds the set's description, the target names and ``meta`` as JSON.
    """
    rollouts = state_set.rollouts
    arrays: dict[str, np.ndarray] = {
        "episode_seeds": np.asarray(rollouts.episode_seeds),
        "state_steps": np.asarray(rollouts.frame_steps[:, -1]),
        "frame_qpos": rollouts.frame_qpos,
        "frame_qvel": rollouts.frame_qvel,
    }
    for group, values in rollouts.targets.items():
        arrays[f"target_{group}"] = values
    for split, backgrounds in state_set.backgrounds.items():
        arrays[f"{split}_video"] = np.array([state_set.videos[split][b.video_index] for b in backgrounds])
        arrays[f"{split}_start"] = np.array([b.start_frame for b in backgrounds])
    for encoder, by_render in latents.items():
        for render, z in by_render.items():
            arrays[f"{encoder}_z_{render}"] = np.asarray(z, dtype=LATENT_DTYPE)
    info = {
        "format": LATENTS_FORMAT,
        "set": state_set.description,
        "target_names": dict(names),
        "encoders": list(latents),
        **(meta or {}),
    }
    path = Path(path)
    with atomic_path(path, ".npz") as tmp:
        np.savez_compressed(tmp, meta=np.array(json.dumps(info)), **arrays)
    return path


def load_state_matched_latents(path: str | Path) -> dict[str, Any]:
    """What :func:`save_state_matched_latents` wrote: ``meta`` (dict), ``latents`` (encoder -> render -> (N, L)),
    ``targets`` (group -> (N, D)), ``episode_seeds``, ``state_steps`` and the other arrays by name."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files if key != "meta"}
        meta = json.loads(str(data["meta"]))
    latents = {
        encoder: {render: arrays[f"{encoder}_z_{render}"] for render in RENDERS if f"{encoder}_z_{render}" in arrays}
        for encoder in meta["encoders"]
    }
    targets = {key.removeprefix("target_"): value for key, value in arrays.items() if key.startswith("target_")}
    return {"meta": meta, "latents": latents, "targets": targets, **arrays}
