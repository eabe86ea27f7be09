"""Trained models for the analyses: find the model of an rl-zoo3 run, load it with its own class, and build the
DistractingDMC environments it was trained on.

An rl-zoo3 run folder (``logs/<algo>/<env>_<n>/``) holds the final model ``<env>.zip``, ``best_model.zip``
(with an evaluation callback), checkpoints, ``<env>/config.yml`` and ``<env>/args.yml`` (the hyperparameters
and the command line) and, for this project's algorithms, ``sb3_dsr_run.json`` (the env kwargs actually used).
The class is found in this order: ``--algo``, the run's ``args.yml``/``sb3_dsr_run.json``, then the zip's saved
attributes (:data:`MODEL_CLASSES`, most specific first).
"""

from __future__ import annotations

import ast
import copy
import importlib
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

from sb3_dsr.common.persistence import MODEL_CLASSES  # the library's table: saved zips are its concern

__all__ = [
    "MODEL_CLASSES",
    "MODEL_FILES",
    "ModelSpec",
    "ProbeInputError",
    "check_observation_space",
    "fresh_model",
    "load_model",
    "make_dmc_env",
    "parse_env_kwargs",
    "resolve_model",
]

#: Which model file of a run folder to read: the final model or the best evaluation's.
MODEL_FILES = ("final", "best")


class ProbeInputError(ValueError):
    """A run, model or environment the analyses cannot use; the message names the problem and the fix."""


@dataclass
class ModelSpec:
    """A model zip and what its run folder says about it.

    :param zip_path: the model file
    :param algo: rl-zoo3 algorithm name (a key of :data:`MODEL_CLASSES`)
    :param env_id: the Gymnasium ID it was trained on (``None`` if only a zip was given)
    :param env_kwargs: the training env's keyword arguments (``{}`` if unknown)
    :param run_dir: the run folder, if one was given
    """

    zip_path: Path
    algo: str
    env_id: str | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    run_dir: Path | None = None


def parse_env_kwargs(items: list[str] | None) -> dict[str, Any]:
    """rl-zoo3's ``key:value`` syntax (``size:64 videos:'test'``); a value is a Python literal, or else the
    plain string (so ``videos:test`` works too)."""
    kwargs: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ProbeInputError(f"--env-kwargs {item!r} is not key:value: write e.g. size:64 videos:'test'.")
        try:
            kwargs[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            kwargs[key] = value
    return kwargs


def _saved_data(zip_path: Path) -> dict[str, Any]:
    try:
        with zipfile.ZipFile(zip_path) as archive:
            return json.loads(archive.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as error:
        raise ProbeInputError(
            f"{zip_path} is not a Stable-Baselines3 model zip ({error}): pass a run folder or a zip written by "
            "model.save() / rl-zoo3."
        ) from error


def _algo_of_zip(zip_path: Path) -> str:
    keys = set(_saved_data(zip_path))
    for algo, (_, _, markers) in MODEL_CLASSES.items():
        if set(markers) <= keys:
            return algo
    raise ProbeInputError(
        f"{zip_path} was saved by none of the classes the analyses know ({', '.join(MODEL_CLASSES)}): pass "
        "--algo, or add its class to sb3_dsr.common.persistence.MODEL_CLASSES."
    )


def _yaml(path: Path) -> dict[str, Any]:
    import yaml

    if not path.is_file():
        return {}
    with open(path) as file:
        return yaml.load(file, Loader=yaml.UnsafeLoader) or {}


def _run_info(run_dir: Path) -> tuple[str | None, str | None, dict[str, Any]]:
    """(algo, env ID, env kwargs) recorded in a run folder; ``None`` / ``{}`` where it records nothing."""
    from sb3_dsr.zoo import RUN_FILE

    run_file = run_dir / RUN_FILE
    if run_file.is_file():
        run = json.loads(run_file.read_text())
        return run.get("algo"), run.get("env"), dict(run.get("env_kwargs") or {})
    for args_file in run_dir.glob("*/args.yml"):
        args = _yaml(args_file)
        config = _yaml(args_file.parent / "config.yml")
        env_kwargs = config.get("env_kwargs") or {}
        if isinstance(env_kwargs, str):
            env_kwargs = ast.literal_eval(env_kwargs)
        return args.get("algo"), args.get("env"), {**env_kwargs, **(args.get("env_kwargs") or {})}
    return None, None, {}


def resolve_model(path: str | Path, which: str = "final", algo: str | None = None) -> ModelSpec:
    """The model of a run folder (``which``: ``"final"`` = ``<env>.zip``, ``"best"`` = ``best_model.zip``) or
    a model zip, with the algorithm and training env kwargs that its run recorded.

    :param path: an rl-zoo3 run folder or a model zip
    :param which: ``"final"`` or ``"best"`` (only for a run folder)
    :param algo: the algorithm, overriding what the run or the zip says
    """
    if which not in MODEL_FILES:
        raise ProbeInputError(f"which={which!r} is unknown: use one of {MODEL_FILES}.")
    if algo is not None and algo not in MODEL_CLASSES:
        raise ProbeInputError(f"--algo {algo!r} is unknown: use one of {', '.join(MODEL_CLASSES)}.")
    path = Path(path)
    if not path.exists():
        raise ProbeInputError(f"{path} does not exist: pass an rl-zoo3 run folder (logs/<algo>/<env>_<n>) or a zip.")
    run_dir: Path | None = None
    run_algo, env_id, env_kwargs = None, None, {}
    if path.is_dir():
        run_dir = path
        run_algo, env_id, env_kwargs = _run_info(path)
        if env_id is None:  # no args.yml: the final model is the only zip named after an env ID
            names = [p.stem for p in path.glob("*.zip") if p.stem.split("_")[0] not in ("best", "rl")]
            env_id = names[0] if len(names) == 1 else None
        candidates = {"final": path / f"{env_id}.zip" if env_id else None, "best": path / "best_model.zip"}
        zip_path = candidates[which]
        if zip_path is None or not zip_path.is_file():
            found = sorted(p.name for p in path.glob("*.zip"))
            other = "best" if which == "final" else "final"
            runs = sorted(str(p.parent) for p in path.glob("*/*.zip"))
            if candidates[other] is not None and candidates[other].is_file():
                hint = f"pass --model {other} ({candidates[other].name})"
            elif found:
                hint = "pass one of them as the path"
            elif runs:
                hint = f"this looks like a folder of runs: pass one run folder, e.g. {runs[0]}"
            else:
                hint = "train it to the end first (rl-zoo3 writes <env>.zip when training ends)"
            raise ProbeInputError(
                f"{path} holds no {which} model ({zip_path.name if zip_path else '<env>.zip'}; zips there: "
                f"{', '.join(found) or 'none'}): {hint}."
            )
    elif path.suffix == ".zip":
        zip_path = path
        from sb3_dsr.zoo import RUN_FILE

        if (path.parent / RUN_FILE).is_file() or any(path.parent.glob("*/args.yml")):
            # A zip inside its run folder: the run still says how its env was made.
            run_dir = path.parent
            run_algo, env_id, env_kwargs = _run_info(run_dir)
    else:
        raise ProbeInputError(f"{path} is neither a run folder nor a model zip: pass one of them.")
    algo = algo or run_algo or _algo_of_zip(zip_path)
    if algo not in MODEL_CLASSES:
        raise ProbeInputError(
            f"{path} was trained with {algo!r}, which the analyses cannot load (known: {', '.join(MODEL_CLASSES)}): "
            "add it to sb3_dsr.common.persistence.MODEL_CLASSES."
        )
    return ModelSpec(zip_path=zip_path, algo=algo, env_id=env_id, env_kwargs=env_kwargs, run_dir=run_dir)


def model_class(algo: str) -> type:
    """The class of an rl-zoo3 algorithm name of :data:`MODEL_CLASSES`."""
    module, name, _ = MODEL_CLASSES[algo]
    return getattr(importlib.import_module(module), name)


def load_model(spec: ModelSpec, device: str = "auto") -> Any:
    """The model of ``spec``, loaded with its own class (no replay memory is reserved)."""
    return model_class(spec.algo).load(spec.zip_path, device=device)


def fresh_model(spec: ModelSpec, seed: int | None = None, device: str = "auto") -> Any:
    """A model of the same class and settings as ``spec``'s, with freshly initialised networks: the untrained
    floor of the probes. Built from the run's own seed unless ``seed`` is given."""
    model = load_model(spec, device)
    if seed is not None:
        model.seed = seed
    model._setup_model()  # new networks from the saved settings, seeded by model.seed
    return model


def _is_dmc_id(env_id: str) -> bool:
    try:
        spec = gym.spec(env_id)
    except gym.error.Error as error:
        raise ProbeInputError(
            f"{env_id!r} is not a registered environment ({error}): use a DistractingDMC ID such as "
            "DistractingDMC-reacher-easy-v0 (import envs registers them)."
        ) from error
    return spec.entry_point == "envs.dmc:DistractingDMCEnv"


def make_dmc_env(env_id: str, env_kwargs: dict[str, Any], videos: str) -> Any:
    """The unwrapped DistractingDMC env ``env_id`` with the training ``env_kwargs`` and the video split ``videos``.

    Only the video split changes; everything else (size, frame stack, action repeat, protocol, distractions)
    is the training env's.
    """
    import envs  # noqa: F401 - registers the IDs

    if not _is_dmc_id(env_id):
        raise ProbeInputError(
            f"{env_id} is not a DistractingDMC environment: the probe reads dm_control's physics state and "
            "re-renders it behind other videos, which only envs.dmc.DistractingDMCEnv can do. Use a "
            "DistractingDMC-<domain>-<task>-v0 ID (e.g. DistractingDMC-reacher-easy-v0)."
        )
    kwargs = {**copy.deepcopy(env_kwargs), "videos": videos}
    return gym.make(env_id, **kwargs).unwrapped


def check_observation_space(model: Any, env: Any, spec: ModelSpec) -> None:
    """Refuse an env whose observations the model was not trained on, naming the env kwargs to pass."""
    trained, given = tuple(model.observation_space.shape), tuple(env.observation_space.shape)
    if trained == given:
        return
    channels, height, width = trained
    hint = f"--env-kwargs size:{height}" if height == width else "the training env's size"
    if channels != given[0]:
        hint += f" frame_stack:{channels // 3}"
    where = (
        f" (its run folder records env_kwargs={spec.env_kwargs})"
        if spec.env_kwargs
        else " (no run folder records the training env kwargs: pass them)"
    )
    raise ProbeInputError(
        f"{spec.zip_path} was trained on observations of shape {trained}, but this env gives {given}{where}: "
        f"make the env as in training, e.g. with {hint}."
    )
