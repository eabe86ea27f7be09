"""t-SNE of latents (the DSR paper's Fig. 6): the same states behind training and unseen test videos.

``python -m sb3_dsr.analysis.tsne RUN_A RUN_B --env ID --out docs/tsne_<task>.png``

States are played on the task with each model's policy and with random actions (the same states for every
model); each state is drawn once behind a training video and once behind a test video (random video and
start frame each), so a pair differs only in its background. Every model encodes both, and t-SNE embeds the
2 x ``states`` latents of one model in 2-D. One panel per model, side by side: circles are training-video
renderings, triangles test-video ones, grey segments join a few pairs, and the colour is the model's own
value estimate (``min_i Q_i(z, pi(z))``, as in the paper), the reward, or a state quantity. An invariant
latent puts the two renderings of a state together; the panel title gives the latent-space
``pair_distance_ratio``: the median distance between the two renderings of a state over the median
distance between renderings of two different states (0 = background ignored, about 1 = the background
dominates). t-SNE needs scikit-learn: ``pip install sb3-dsr[analysis]``.

A grid's runs finish at different times, often on different machines, and models are not kept: so the
evidence step saves each run's latents right after it (:func:`run_latents`, :func:`save_latents`: the run's
own policy's episodes and random-action episodes that are the same for every run of a task and seed, behind
both video splits) and draws the figure later from those files alone (:func:`tsne_from_latents`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_dsr.analysis.dmc_states import TARGET_GROUPS, target_names
from sb3_dsr.analysis.encoding import encode, module_device
from sb3_dsr.analysis.rollouts import Rollouts, collect, concatenate, rerender, sample_backgrounds
from sb3_dsr.analysis.runs import (
    MODEL_FILES,
    ModelSpec,
    ProbeInputError,
    check_observation_space,
    load_model,
    make_dmc_env,
    parse_env_kwargs,
    resolve_model,
)
from sb3_dsr.common.atomic import atomic_path, write_text_atomic
from sb3_dsr.zoo.provenance import machine_record

__all__ = [
    "PAIRS_DRAWN",
    "STATES",
    "colour_values",
    "embed",
    "latents_entry",
    "load_latents",
    "main",
    "paired_observations",
    "pair_distance_ratio",
    "panel_from_latents",
    "plot_tsne",
    "run_latents",
    "run_tsne",
    "save_latents",
    "tsne_from_latents",
    "tsne_panels",
    "write_tsne_outputs",
]

#: States per figure (each drawn twice) by default, and the pairs joined by a segment in each panel.
STATES = 300
PAIRS_DRAWN = 12


def paired_observations(
    envs_by_split: dict[str, Any], rollouts: Rollouts, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Each sample of ``rollouts`` behind one random training-video frame and one random test-video frame.

    :param envs_by_split: unwrapped DistractingDMC envs of the rollouts' settings, ``{"train": ..., "test": ...}``
    :return: ``(train_video_observations, test_video_observations)``, each (N, 3k, H, W) uint8
    """
    rng = np.random.default_rng(seed)
    span = int((rollouts.frame_steps[:, -1] - rollouts.frame_steps[:, 0]).max())
    pairs = []
    for split in ("train", "test"):
        env = envs_by_split[split]
        backgrounds = [sample_backgrounds(env, 1, rng, span) for _ in range(len(rollouts))]
        pairs.append(rerender(env, rollouts, backgrounds)[:, 0])
    return pairs[0], pairs[1]


def pair_distance_ratio(z_a: np.ndarray, z_b: np.ndarray, seed: int = 0) -> float:
    """Median distance between rows of ``z_a`` and ``z_b`` of the same index, over the median distance between
    rows of different indices (a random derangement): 0 when each pair coincides, about 1 when pairs are no
    closer than unrelated points."""
    if len(z_a) != len(z_b) or len(z_a) < 2:
        raise ValueError(f"pair_distance_ratio needs two arrays of the same length >= 2, got {len(z_a)}, {len(z_b)}")
    rng = np.random.default_rng(seed)
    shift = rng.integers(1, len(z_a))
    other = (np.arange(len(z_a)) + shift) % len(z_a)  # never the same index
    same = np.linalg.norm(z_a - z_b, axis=1)
    different = np.linalg.norm(z_a - z_b[other], axis=1)
    scale = float(np.median(different))
    return float(np.median(same) / scale) if scale > 0 else 0.0


def _value(model: Any, latents: np.ndarray) -> np.ndarray:
    """The model's own state value of latents: the smallest Q head at the policy's deterministic action."""
    policy = model.policy
    device = module_device(policy)
    with th.no_grad():
        z = th.as_tensor(latents, dtype=th.float32, device=device)
        q = policy.critic.q_values(z, policy.actor.mean_action(z))
        return th.min(th.cat(q, dim=1), dim=1).values.cpu().numpy().astype(np.float64)


def colour_values(
    colour: str, model: Any, latents: np.ndarray, rollouts: Rollouts, names: dict[str, list[str]]
) -> np.ndarray:
    """The colour of each point: ``"value"`` (the model's own), ``"reward"``, or a state dimension's name
    (e.g. ``"finger_to_target_dist"``, ``"cos(shoulder)"``, ``"dshoulder"``)."""
    if colour == "value":
        return _value(model, latents)
    for group in TARGET_GROUPS:
        if colour in names[group]:
            return rollouts.targets[group][:, names[group].index(colour)]
    choices = ["value", *[name for group in TARGET_GROUPS for name in names[group]]]
    raise ProbeInputError(f"--colour {colour!r} is unknown for this task: use one of {', '.join(choices)}.")


def embed(latents: np.ndarray, seed: int = 0, perplexity: float = 30.0) -> np.ndarray:
    """2-D t-SNE of latents (N, L) (PCA initialisation, perplexity capped below N / 3)."""
    try:
        from sklearn.manifold import TSNE
    except ImportError as error:
        raise ImportError(
            "t-SNE needs scikit-learn: pip install 'sb3-dsr[analysis]' (or pip install -c constraints.txt "
            "scikit-learn)."
        ) from error
    perplexity = min(perplexity, (len(latents) - 1) / 3.0)
    return TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(latents)


def latents_entry(
    label: str, model: Any, observations: tuple[np.ndarray, np.ndarray], rollouts: Rollouts, colour: str, names: Any
) -> dict[str, Any]:
    """One model's latents of the paired observations and the colour of each: what a panel is made of.

    :param observations: ``(train_video_observations, test_video_observations)`` of :func:`paired_observations`
    :return: ``{"label", "class", "z_train", "z_test", "colours"}``; latents (N, L) float32, colours (2N,)
    """
    z_train, z_test = (encode(model.policy.encoder, obs) for obs in observations)
    colours = np.concatenate([colour_values(colour, model, z, rollouts, names) for z in (z_train, z_test)])
    return {
        "label": label,
        "class": type(model).__name__,
        "z_train": z_train.astype(np.float32),
        "z_test": z_test.astype(np.float32),
        "colours": colours,
    }


def panel_from_latents(entry: dict[str, Any], seed: int = 0) -> dict[str, Any]:
    """The t-SNE panel of one :func:`latents_entry`: the embedding and the pair distance ratios."""
    z_train, z_test = entry["z_train"], entry["z_test"]
    n = len(z_train)
    points = embed(np.concatenate([z_train, z_test]), seed)
    return {
        "label": entry["label"],
        "class": entry["class"],
        "points": points,
        "colours": entry["colours"],
        "n_states": n,
        "pair_distance_ratio": pair_distance_ratio(z_train, z_test, seed),
        "tsne_pair_distance_ratio": pair_distance_ratio(points[:n], points[n:], seed),
    }


def tsne_panels(
    models: dict[str, Any],
    envs_by_split: dict[str, Any],
    rollouts: Rollouts,
    colour: str = "value",
    seed: int = 0,
) -> list[dict[str, Any]]:
    """One panel per model: the t-SNE embedding of its latents of the same states behind training and test
    videos, the colours, and the latent-space pair distance ratio.

    :param models: label -> trained model (its ``policy.encoder``, and its critic for ``colour="value"``)
    :param envs_by_split: ``{"train": env, "test": env}`` (unwrapped DistractingDMC envs)
    :param rollouts: the states
    :param colour: see :func:`colour_values`
    :param seed: seeds the backgrounds, t-SNE and the pair statistic
    """
    observations = paired_observations(envs_by_split, rollouts, seed)
    names = target_names(envs_by_split["test"])
    return [
        panel_from_latents(latents_entry(label, model, observations, rollouts, colour, names), seed)
        for label, model in models.items()
    ]


def plot_tsne(panels: list[dict[str, Any]], out: str | Path, colour: str, title: str = "") -> Path:
    """Write the panels side by side as a PNG (through a temporary file and an atomic rename)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.8), squeeze=False)
    n = panels[0]["n_states"]
    joined = np.random.default_rng(0).choice(n, size=min(PAIRS_DRAWN, n), replace=False)  # the same in every panel
    for ax, panel in zip(axes[0], panels, strict=True):
        points, colours = panel["points"], panel["colours"]
        for i in joined:
            ax.plot(*np.stack([points[i], points[n + i]]).T, color="0.6", linewidth=0.7, zorder=1)
        low, high = float(np.min(colours)), float(np.max(colours))
        style = dict(c=None, cmap="viridis", vmin=low, vmax=high if high > low else low + 1e-6, zorder=2)
        ax.scatter(*points[:n].T, **{**style, "c": colours[:n]}, marker="o", s=14, label="training videos")
        scatter = ax.scatter(*points[n:].T, **{**style, "c": colours[n:]}, marker="^", s=16, label="test videos")
        fig.colorbar(scatter, ax=ax, label=colour)
        name = panel["label"] if panel["label"] == panel["class"] else f"{panel['label']} ({panel['class']})"
        ax.set_title(f"{name}\npair distance ratio {panel['pair_distance_ratio']:.2f}")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.legend(loc="lower right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out, ".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return out


def _load_runs(
    paths: Sequence[str | Path], env_id: str, which: str, env_kwargs: dict[str, Any] | None, device: str
) -> tuple[list[ModelSpec], list[Any], dict[str, Any]]:
    """The runs' specs and models, each checked to be a run of ``env_id``, and the env kwargs to draw with: the
    first run's with ``env_kwargs`` on top, less ``videos`` (each split gets its own)."""
    specs = [resolve_model(path, which) for path in paths]
    for spec in specs:
        if spec.env_id is not None and spec.env_id != env_id:
            raise ProbeInputError(f"{spec.run_dir} is a run of {spec.env_id}, not of {env_id}: pass runs of {env_id}.")
    kwargs = {**specs[0].env_kwargs, **(env_kwargs or {})}
    kwargs.pop("videos", None)
    return specs, [load_model(spec, device) for spec in specs], kwargs


@contextlib.contextmanager
def _video_envs(
    env_id: str, kwargs: dict[str, Any], specs: Sequence[ModelSpec], models: Sequence[Any]
) -> Iterator[dict[str, Any]]:
    """``{"train": env, "test": env}`` of ``kwargs``, checked against every model's observation space, closed after."""
    envs_by_split = {split: make_dmc_env(env_id, kwargs, split) for split in ("train", "test")}
    try:
        for model, spec in zip(models, specs, strict=True):
            check_observation_space(model, envs_by_split["train"], spec)
        yield envs_by_split
    finally:
        for env in envs_by_split.values():
            env.close()


def _pick_states(parts: Sequence[Rollouts], n_states: int, seed: int) -> Rollouts:
    """``n_states`` samples (in their original order) drawn without replacement from the pooled ``parts``."""
    pool = concatenate(parts)
    rng = np.random.default_rng(seed)
    return pool.subset(np.sort(rng.choice(len(pool), size=min(n_states, len(pool)), replace=False)))


def _panel_stats(panels: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Each panel's JSON-ready statistics, by label."""
    keys = ("class", "pair_distance_ratio", "tsne_pair_distance_ratio")
    return {panel["label"]: {key: panel[key] for key in keys} for panel in panels}


def run_tsne(
    paths: Sequence[str | Path],
    env_id: str,
    labels: Sequence[str] | None = None,
    n_states: int = STATES,
    episodes: int = 2,
    colour: str = "value",
    which: str = "final",
    env_kwargs: dict[str, Any] | None = None,
    max_steps: int | None = None,
    seed: int = 0,
    device: str = "auto",
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The t-SNE panels of the models at ``paths`` (run folders or zips of one task) and their statistics.

    :param paths: the runs, one panel each
    :param env_id: the DistractingDMC ID they were trained on
    :param labels: one label per run (default: the class names)
    :param n_states: states, each drawn behind a training and a test video
    :param episodes: episodes per action source (each model's policy, and random actions)
    :param colour: see :func:`colour_values`
    :param which: ``"final"`` or ``"best"`` model of a run folder
    :param env_kwargs: env kwargs over the first run's (``videos`` is set here)
    :param max_steps: agent steps per episode (``None``: whole episodes)
    :param seed: seeds the episodes, backgrounds and t-SNE
    :param device: torch device of the models
    :return: ``(panels, stats)``: the panels for :func:`plot_tsne` and a JSON-ready summary
    """
    if labels is not None and len(labels) != len(paths):
        raise ProbeInputError(f"--labels: give one per run ({len(paths)}), got {len(labels)}.")
    specs, models, kwargs = _load_runs(paths, env_id, which, env_kwargs, device)
    labels = list(labels or [type(model).__name__ for model in models])
    if len(set(labels)) != len(labels):
        labels = [f"{label} ({i + 1})" for i, label in enumerate(labels)]
    with _video_envs(env_id, kwargs, specs, models) as envs_by_split:
        parts = [
            collect(
                envs_by_split["test"],
                episodes,
                seed + 100_000 * (i + 1),
                act=(lambda obs, m=model: m.predict(obs, deterministic=True)[0]),
                source=f"policy:{label}",
                max_steps=max_steps,
            )
            for i, (label, model) in enumerate(zip(labels, models, strict=True))
        ]
        parts.append(collect(envs_by_split["test"], episodes, seed, source="random", max_steps=max_steps))
        rollouts = _pick_states(parts, n_states, seed)
        panels = tsne_panels(dict(zip(labels, models, strict=True)), envs_by_split, rollouts, colour, seed)
    stats = {
        "env": env_id,
        "runs": [str(spec.zip_path) for spec in specs],
        "states": len(rollouts),
        "colour": colour,
        "seed": seed,
        "panels": _panel_stats(panels),
    }
    return panels, stats


def run_latents(
    path: str | Path,
    env_id: str,
    label: str | None = None,
    n_states: int = STATES,
    episodes: int = 2,
    colour: str = "value",
    which: str = "final",
    env_kwargs: dict[str, Any] | None = None,
    max_steps: int | None = None,
    seed: int = 0,
    device: str = "auto",
) -> dict[str, Any]:
    """One run's t-SNE latents, for a figure drawn later without the model (:func:`tsne_from_latents`).

    The states are ``episodes`` of the run's own policy and ``episodes`` of random actions (the same for every
    run of ``env_id`` with this ``seed``), subsampled to ``n_states``, each behind a training and a test video.
    The arguments are those of :func:`run_tsne`, for one run.

    :return: a :func:`latents_entry` with the states' identity (``state_sources``, ``episode_seeds`` and the
        physics step ``state_steps`` of each, (N,) arrays), ``env``, ``run``, ``colour``, ``seed`` and
        ``sources`` (states per action source) added; :func:`save_latents` writes it
    """
    (spec,), (model,), kwargs = _load_runs([path], env_id, which, env_kwargs, device)
    label = label or type(model).__name__
    with _video_envs(env_id, kwargs, [spec], [model]) as envs_by_split:
        policy = collect(
            envs_by_split["test"],
            episodes,
            seed + 100_000,
            act=lambda obs: model.predict(obs, deterministic=True)[0],
            source="policy",
            max_steps=max_steps,
        )
        random = collect(envs_by_split["test"], episodes, seed, source="random", max_steps=max_steps)
        rollouts = _pick_states([policy, random], n_states, seed)
        observations = paired_observations(envs_by_split, rollouts, seed)
        entry = latents_entry(label, model, observations, rollouts, colour, target_names(envs_by_split["test"]))
    sources, counts = np.unique(rollouts.sources, return_counts=True)
    entry.update(
        state_sources=np.asarray(rollouts.sources).astype(str),
        episode_seeds=np.asarray(rollouts.episode_seeds),
        state_steps=np.asarray(rollouts.frame_steps[:, -1]),
        env=env_id,
        run=str(spec.zip_path),
        colour=colour,
        seed=seed,
        sources={str(k): int(v) for k, v in zip(sources, counts, strict=True)},
        machine=machine_record(model),  # the encoder's dtype on this machine decides the latents' rounding
    )
    return entry


_LATENT_ARRAYS = ("z_train", "z_test", "colours", "state_sources", "episode_seeds", "state_steps")


def save_latents(entry: dict[str, Any], path: str | Path) -> Path:
    """Write a :func:`run_latents` entry as a compressed ``.npz`` (arrays, and the rest as JSON), atomically."""
    path = Path(path)
    meta = {k: v for k, v in entry.items() if k not in _LATENT_ARRAYS}
    with atomic_path(path, ".npz") as tmp:
        np.savez_compressed(tmp, meta=np.array(json.dumps(meta)), **{k: entry[k] for k in _LATENT_ARRAYS})
    return path


def load_latents(path: str | Path) -> dict[str, Any]:
    """The entry that :func:`save_latents` wrote."""
    with np.load(path, allow_pickle=False) as data:
        return {**json.loads(str(data["meta"])), **{k: data[k] for k in _LATENT_ARRAYS}}


def tsne_from_latents(entries: Sequence[dict[str, Any]], seed: int = 0) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The panels and statistics of :func:`run_tsne` from saved :func:`run_latents` entries of one task, one
    panel per entry in the given order. Each panel's states are its own run's (see :func:`run_latents`).

    :param seed: seeds t-SNE and the pair statistic
    """
    envs = {entry["env"] for entry in entries}
    if len(envs) != 1:
        raise ProbeInputError(f"t-SNE latents of one task are needed, got {sorted(envs)}.")
    colours = {entry["colour"] for entry in entries}
    if len(colours) != 1:
        raise ProbeInputError(f"the latents are coloured differently ({sorted(colours)}): save them with one colour.")
    panels = [panel_from_latents(entry, seed) for entry in entries]
    stats = {
        "env": envs.pop(),
        "runs": [entry["run"] for entry in entries],
        "states": min(len(entry["z_train"]) for entry in entries),
        "states_of": "each run's own policy and random actions",
        "colour": colours.pop(),
        "seed": seed,
        "panels": _panel_stats(panels),
    }
    return panels, stats


def write_tsne_outputs(
    panels: list[dict[str, Any]], stats: dict[str, Any], png: str | Path, json_path: str | Path | None = None
) -> list[Path]:
    """Write the figure (and the statistics, if ``json_path``), each atomically; returns the paths written."""
    written = [
        plot_tsne(
            panels, png, stats["colour"], title=f"{stats['env']}: the same states behind training and test videos"
        )
    ]
    if json_path is not None:
        write_text_atomic(json_path, json.dumps(stats, indent=2) + "\n")
        written.append(Path(json_path))
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sb3_dsr.analysis.tsne RUN_A RUN_B ... --env ID --out FILE.png``"""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_dsr.analysis.tsne",
        description="t-SNE of the latents of the same states behind training and test videos, one panel per "
        "model (the DSR paper's Fig. 6; docs/evidence.md).",
    )
    parser.add_argument("runs", nargs="+", help="rl-zoo3 run folders or model zips (e.g. a DrQ run and a DrQDSR run)")
    parser.add_argument("--env", required=True, help="DistractingDMC ID the runs were trained on")
    parser.add_argument("--out", required=True, help="the PNG to write, e.g. docs/tsne_reacher-easy.png")
    parser.add_argument("--json", help="also write the panels' statistics (pair distance ratios) here")
    parser.add_argument("--labels", nargs="+", help="one label per run (default: the class names)")
    parser.add_argument("--states", type=int, default=STATES, help="states (each drawn behind two videos)")
    parser.add_argument("--episodes", type=int, default=2, help="episodes per action source (each policy, random)")
    parser.add_argument("--colour", default="value", help="value, reward or a state dimension's name")
    parser.add_argument("--model", choices=MODEL_FILES, default="final", help="a run folder's final or best model")
    parser.add_argument("--env-kwargs", nargs="+", help="env kwargs over the first run's, key:value")
    parser.add_argument("--max-steps", type=int, help="agent steps per episode (default: whole episodes)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto")
    args = parser.parse_args(argv)
    try:
        panels, stats = run_tsne(
            args.runs,
            args.env,
            labels=args.labels,
            n_states=args.states,
            episodes=args.episodes,
            colour=args.colour,
            which=args.model,
            env_kwargs=parse_env_kwargs(args.env_kwargs),
            max_steps=args.max_steps,
            seed=args.seed,
            device=args.device,
        )
    except ProbeInputError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    for path in write_tsne_outputs(panels, stats, args.out, args.json):
        print(f"wrote {path}")
    for label, panel in stats["panels"].items():
        print(
            f"{label}: pair distance ratio {panel['pair_distance_ratio']:.3f} (latent), "
            f"{panel['tsne_pair_distance_ratio']:.3f} (t-SNE plane)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
