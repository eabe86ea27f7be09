"""Checks of what a model loads (the zip of another algorithm, a replay buffer of another env count) and the
episode length that a window of consecutive transitions has to fit in; each error names the cause and the fix."""

from __future__ import annotations

import io
import json
import math
import os
import pathlib
import zipfile
from typing import Any

__all__ = [
    "MODEL_CLASSES",
    "SAVED_BY_KEY",
    "algorithm_name",
    "check_replay_buffer",
    "check_saved_algorithm",
    "episode_step_limit",
    "not_this_algorithm_error",
    "saved_algorithm",
]

#: rl-zoo3 algorithm name -> (module, class, attributes that only this class saves in its zip). Listed most
#: specific first: a zip is given the first class whose attributes it all has (every baseline saves DrQ's too).
MODEL_CLASSES: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "drq_dsr": ("sb3_dsr.drq_dsr.drq_dsr", "DrQDSR", ("dsr_config",)),
    "svea": ("sb3_dsr.svea.svea", "SVEA", ("svea_alpha", "svea_beta")),
    "curl": ("sb3_dsr.curl.curl", "CURL", ("contrastive_lr",)),
    "pad": ("sb3_dsr.pad.pad", "PAD", ("ss_lr",)),
    "drq": ("sb3_dsr.drq.drq", "DrQ", ("n_q_augs", "n_target_augs")),
}

#: The key of a model zip's ``data`` that names the sb3-dsr algorithm that saved it (e.g. ``"DrQDSR"``).
SAVED_BY_KEY = "_sb3_dsr_algorithm"


def algorithm_name(cls: type) -> str:
    """The sb3-dsr algorithm a class is: itself or its nearest ancestor defined in sb3_dsr (so that a user's
    subclass of ``DrQDSR`` saves and loads as a ``DrQDSR``)."""
    for klass in cls.__mro__:
        if klass.__module__.startswith("sb3_dsr."):
            return klass.__name__
    return cls.__name__


def _zip_path(path: str | os.PathLike | io.BufferedIOBase) -> Any:
    if isinstance(path, (str, os.PathLike)):
        path = pathlib.Path(path)
        if not path.exists() and path.with_name(path.name + ".zip").exists():
            return path.with_name(path.name + ".zip")  # SB3's load adds the suffix too
    return path


def _zip_contents(path: str | os.PathLike | io.BufferedIOBase) -> tuple[dict[str, Any], list[str]] | None:
    """The zip's ``data`` (as JSON, values not deserialised) and its file names, or ``None`` if unreadable
    (SB3's own load then says what is wrong)."""
    target = _zip_path(path)
    position = target.tell() if hasattr(target, "tell") else None
    try:
        with zipfile.ZipFile(target) as archive:
            names = archive.namelist()
            data = json.loads(archive.read("data")) if "data" in names else {}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    finally:
        if position is not None:
            target.seek(position)
    return data, names


def saved_algorithm(path: str | os.PathLike | io.BufferedIOBase) -> str | None:
    """The algorithm that saved a model zip: :data:`SAVED_BY_KEY`, else (an older zip) the class whose own
    attributes the zip holds (:data:`MODEL_CLASSES`); ``None`` for another zip (e.g. SB3's SAC)."""
    contents = _zip_contents(path)
    if contents is None:
        return None
    data = contents[0]
    value = data.get(SAVED_BY_KEY)
    if isinstance(value, str):
        return value
    for _module, name, attributes in MODEL_CLASSES.values():
        if all(attribute in data for attribute in attributes):
            return name
    return None


def _load_hint(name: str) -> str:
    zoo = [key for key, (_, class_name, _) in MODEL_CLASSES.items() if class_name == name]  # rl-zoo3's names
    hint = f"{name}.load(path) (from sb3_dsr import {name})"
    return hint + (f", or rl-zoo3's --algo {zoo[0]}" if zoo else "")


def check_saved_algorithm(cls: type, path: str | os.PathLike | io.BufferedIOBase) -> None:
    """Refuse to load a zip that another sb3-dsr algorithm saved, naming it and the ``load`` to use."""
    saved, wanted = saved_algorithm(path), algorithm_name(cls)
    if saved is not None and saved != wanted:
        raise ValueError(
            f"{_describe(path)} was saved by {saved}, not {wanted}: {wanted}.load cannot read its networks and "
            f"optimizers. Load it with {_load_hint(saved)}."
        )


def not_this_algorithm_error(cls: type, path: str | os.PathLike | io.BufferedIOBase, error: Exception) -> Exception:
    """The error of a zip that does not hold what ``cls`` saves (an older zip, which does not name its
    algorithm): which state it lacks or has in excess, and what to do."""
    contents = _zip_contents(path)
    if contents is None:
        return error
    files = sorted(name.removesuffix(".pth") for name in contents[1] if name.endswith(".pth"))
    return ValueError(
        f"{_describe(path)} cannot be loaded by {algorithm_name(cls)}.load ({type(error).__name__}: {error}): it holds "
        f"the state {files}, not what a {algorithm_name(cls)} saves, so another algorithm saved it (e.g. DrQ, "
        "DrQDSR, CURL, PAD or SVEA). Load it with that algorithm's load (rl-zoo3: the --algo it was trained with)."
    )


def _describe(path: Any) -> str:
    return repr(str(path)) if isinstance(path, (str, os.PathLike)) else "the model file"


def check_replay_buffer(model: Any, buffer: Any, path: Any) -> None:
    """Refuse a replay buffer that ``model`` cannot add its steps to: another number of envs or another
    observation or action shape."""
    where = _describe(path).replace("the model file", "the replay buffer file")
    n_saved, n_model = int(getattr(buffer, "n_envs", model.n_envs)), int(model.n_envs)
    if n_saved != n_model:
        raise ValueError(
            f"The replay buffer {where} was filled by {n_saved} envs, and this {type(model).__name__} steps "
            f"{n_model}: a buffer stores its transitions per env, so it cannot take this model's steps. Build the "
            f"model on {n_saved} envs (make_vec_env(..., n_envs={n_saved}); rl-zoo3: n_envs: {n_saved} in the "
            "hyperparameters), or train it without loading this buffer."
        )
    for name in ("observation_space", "action_space"):
        saved, own = getattr(buffer, name, None), getattr(model, name, None)
        if saved is not None and own is not None and getattr(saved, "shape", None) != getattr(own, "shape", None):
            raise ValueError(
                f"The replay buffer {where} holds {name.split('_')[0]}s of shape {saved.shape}, this "
                f"{type(model).__name__}'s env has {own.shape}: it was filled on another env or other env settings "
                "(e.g. size, frame_stack). Load it into a model of those settings, or train without it."
            )


def _attribute(env: Any, name: str) -> list[Any]:
    """Every env's ``name``, or ``[]`` where some env lacks it (asked first: a SubprocVecEnv's worker would
    die of the AttributeError)."""
    try:
        return list(env.get_attr(name)) if env.has_attr(name) else []
    except (AttributeError, NotImplementedError):
        return []


def episode_step_limit(env: Any) -> tuple[int, str] | None:
    """The most agent steps an episode of a VecEnv can last, where its envs say, and who says so: the env's own
    ``max_episode_steps`` attribute (e.g. DistractingDMC's episode in agent steps, action repeat counted) or its
    ``TimeLimit`` (the spec's ``max_episode_steps``); the smallest of the two. ``None`` where neither is known."""
    found: list[tuple[int, str]] = []
    for value in _attribute(env, "max_episode_steps"):
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0:
            found.append((int(value), "the env's max_episode_steps"))
    for spec in _attribute(env, "spec"):
        steps = getattr(spec, "max_episode_steps", None)
        if isinstance(steps, int) and steps > 0:
            found.append((steps, f"the TimeLimit of {getattr(spec, 'id', 'the env')} (max_episode_steps)"))
    for steps in _attribute(env, "_max_episode_steps"):  # a TimeLimit wrapped around an env without a spec
        if isinstance(steps, int) and not isinstance(steps, bool) and steps > 0:
            found.append((steps, "the TimeLimit wrapper (max_episode_steps)"))
    return min(found) if found else None
