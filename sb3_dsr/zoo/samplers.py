"""Optuna search spaces of sb3-dsr's algorithms for rl-zoo3's ``-optimize`` (``--n-trials``, ``--sampler``, ...).

rl-zoo3 looks a sampler up in ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER[algo]`` and calls it as
``sampler(trial, n_actions, n_envs, additional_args)`` (rl-zoo3 2.8 and 2.9); the dict it returns updates the
YAML's hyperparameters for that trial (``kwargs.update``: a key given here replaces the YAML's whole value).
``HYPERPARAMS_CONVERTER[algo](trial.params)`` turns a finished trial's parameters back into hyperparameters
(``--storage ... --study-name ... --trial-id``). The start-up hook adds :data:`SAMPLERS` and :data:`CONVERTERS`
to those dicts (:func:`register_samplers`, from :mod:`sb3_dsr.zoo.patches`).

The space is SAC's (``sample_sac_params``: ``one_minus_gamma``, ``learning_rate``, ``batch_size_pow``,
``train_freq`` with one gradient step per environment step, ``tau``) sized for pixels, plus the replay size
and the initial temperature, plus each algorithm's own: see :data:`SEARCH_SPACE`. Not searched: the network
(``policy_kwargs``: Table A1's, from the YAML), ``learning_starts`` and everything else the YAML sets.

Two things a sampler cannot see come from :class:`~sb3_dsr.zoo.experiment.DSRExperimentManager` through
:func:`search_context`: the episode length of the training env (DSR's ``T`` must fit in an episode) and the
YAML's ``dsr_kwargs`` (the sampled DSR options are put on top of them, so a YAML's ``preset`` stays).
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable, Iterator, Mapping
from contextvars import ContextVar
from typing import Any

__all__ = [
    "CONVERTERS",
    "SAMPLERS",
    "SEARCH_SPACE",
    "SEQ_LEN_MAX",
    "SPACES",
    "Param",
    "convert_params",
    "sample_params",
    "SearchContext",
    "register_samplers",
    "search_context",
]

#: The largest DSR ``T`` searched (Table A1: 3); the episode length lowers it further.
SEQ_LEN_MAX = 6
#: Replay sizes searched, in agent steps. The frame-once buffer holds about 1.05 frames per transition: 100K
#: transitions of 3 stacked 84x84 RGB frames are 2.1 GiB (docs/buffer.md), 0.7 GiB at 48x48.
BUFFER_SIZES = (10_000, 30_000, 100_000)


@dataclasses.dataclass(frozen=True)
class Param:
    """One searched parameter: Optuna's ``suggest_<kind>(name, low, high, step=, log=)`` or ``choices``."""

    name: str
    kind: str  # "float", "int" or "categorical"
    low: float = 0
    high: float = 0
    log: bool = False
    step: int = 1
    choices: tuple[Any, ...] = ()
    note: str = ""

    def suggest(self, trial: Any, high: float | None = None) -> Any:
        """Sample this parameter in ``trial`` (``high``: a lower upper bound than the table's)."""
        top = self.high if high is None else high
        if self.kind == "float":
            return trial.suggest_float(self.name, self.low, top, log=self.log)
        if self.kind == "int":
            return trial.suggest_int(self.name, int(self.low), int(top), step=self.step)
        return trial.suggest_categorical(self.name, list(self.choices))

    def describe(self) -> str:
        """The range as docs/experiments.md writes it, e.g. ``1e-4 - 2e-3, log``."""
        if self.kind == "categorical":
            text = ", ".join(f"{choice:,}" if isinstance(choice, int) else str(choice) for choice in self.choices)
        else:
            text = f"{self.low:g} - {self.high:g}"
            text += ", log" if self.log else (f", step {self.step}" if self.step != 1 else "")
        return f"{text} ({self.note})" if self.note else text


#: Each part of the search space: SAC's (all five algorithms) and each algorithm's own.
SEARCH_SPACE: dict[str, tuple[Param, ...]] = {
    "sac": (
        Param("learning_rate", "float", 1e-4, 2e-3, log=True),
        Param("one_minus_gamma", "float", 1e-3, 3e-2, log=True, note="gamma 0.97 - 0.999"),
        Param("batch_size_pow", "int", 5, 7, note="batch 32, 64, 128"),
        Param("buffer_size", "categorical", choices=BUFFER_SIZES),
        Param("tau", "float", 2e-3, 5e-2, log=True),
        Param("train_freq", "int", 1, 4, note="gradient_steps = train_freq"),
        Param("init_temperature", "float", 1e-2, 1.0, log=True, note="ent_coef auto_<value>"),
    ),
    "drq": (
        Param("augmentation_pad", "int", 2, 8, step=2, note="shift in pixels"),
        Param("n_target_augs", "int", 1, 3, note="K"),
        Param("n_q_augs", "int", 1, 3, note="M"),
    ),
    "dsr": (
        Param("seq_len", "int", 2, SEQ_LEN_MAX, note="T; at most the episode length"),
        Param("n_freqs", "int", 5, 40, step=5),
        Param("adaptive_c", "float", 3e-2, 3.0, log=True, note="c"),
        Param("reward_weight", "float", 0.1, 10.0, log=True),
        Param("inverse_weight", "float", 0.1, 10.0, log=True),
        Param("forward_weight", "float", 0.1, 10.0, log=True),
    ),
    "curl": (
        Param("contrastive_lr", "float", 1e-4, 3e-3, log=True),
        Param("contrastive_update_interval", "int", 1, 4),
    ),
    "pad": (
        Param("ss_lr", "float", 1e-4, 3e-3, log=True),
        Param("ss_encoder_lr", "float", 1e-4, 3e-3, log=True),
        Param("ss_update_interval", "int", 1, 4),
    ),
    "svea": (
        Param("svea_alpha", "float", 0.1, 1.0),
        Param("svea_beta", "float", 0.1, 1.0),
    ),
}
#: The parts of :data:`SEARCH_SPACE` each algorithm samples.
SPACES = {
    "drq": ("sac", "drq"),
    "drq_dsr": ("sac", "drq", "dsr"),
    "curl": ("sac", "curl"),
    "pad": ("sac", "pad"),
    "svea": ("sac", "svea"),
}
_DSR_PARAMS = tuple(param.name for param in SEARCH_SPACE["dsr"])


@dataclasses.dataclass(frozen=True)
class SearchContext:
    """What a sampler needs beyond rl-zoo3's arguments.

    :param episode_steps: agent steps per episode of the training env (None: unknown, ``T`` up to
        :data:`SEQ_LEN_MAX`)
    :param dsr_kwargs: the YAML's ``dsr_kwargs`` (a preset name, a dict of options, a ``DSRConfig`` or None),
        under the sampled DSR options
    """

    episode_steps: int | None = None
    dsr_kwargs: Any = None


_CONTEXT: ContextVar[SearchContext | None] = ContextVar("sb3_dsr_search_context", default=None)


def _context() -> SearchContext:
    return _CONTEXT.get() or SearchContext()


@contextlib.contextmanager
def search_context(episode_steps: int | None = None, dsr_kwargs: Any = None) -> Iterator[SearchContext]:
    """Give the samplers called inside the block (in this thread) the episode length and the YAML's DSR options."""
    context = SearchContext(episode_steps, dsr_kwargs)
    token = _CONTEXT.set(context)
    try:
        yield context
    finally:
        _CONTEXT.reset(token)


def _seq_len_max(steps: int | None) -> int:
    if steps is None:
        return SEQ_LEN_MAX
    if steps < 2:
        raise ValueError(
            f"The training env's episodes are {steps} agent step(s) long, and DSR's T (seq_len) must be >= 2 and "
            "fit in an episode: use an env with longer episodes (DistractingDMC: a smaller action_repeat)."
        )
    return min(SEQ_LEN_MAX, steps)


def sample_params(trial: Any, parts: tuple[str, ...]) -> dict[str, Any]:
    """The raw parameters of the ``parts`` of :data:`SEARCH_SPACE`, sampled in ``trial`` (``trial.params``)."""
    params: dict[str, Any] = {}
    for part in parts:
        for param in SEARCH_SPACE[part]:
            high = _seq_len_max(_context().episode_steps) if param.name == "seq_len" else None
            params[param.name] = param.suggest(trial, high)
    if "one_minus_gamma" in params:
        trial.set_user_attr("gamma", 1 - params["one_minus_gamma"])
        trial.set_user_attr("batch_size", 2 ** params["batch_size_pow"])
    return params


def _base_dsr_kwargs(value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if isinstance(value, str):
        return {"preset": value}
    if isinstance(value, Mapping):
        return dict(value)
    if dataclasses.is_dataclass(value):  # a DSRConfig: all its fields
        return dataclasses.asdict(value)
    raise TypeError(f"dsr_kwargs={value!r}: give a preset name, a dict of DSRConfig options or a DSRConfig.")


def convert_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """A trial's parameters (``trial.params``) as the algorithm's hyperparameters; any of the five algorithms."""
    hyperparams = dict(params)
    hyperparams["gamma"] = 1 - hyperparams.pop("one_minus_gamma")
    hyperparams["batch_size"] = 2 ** hyperparams.pop("batch_size_pow")
    hyperparams["gradient_steps"] = hyperparams["train_freq"]  # one gradient step per env step, as rl-zoo3's SAC
    hyperparams["ent_coef"] = f"auto_{hyperparams.pop('init_temperature')}"
    dsr = {name: hyperparams.pop(name) for name in _DSR_PARAMS if name in hyperparams}
    if dsr:
        hyperparams["dsr_kwargs"] = {**_base_dsr_kwargs(_context().dsr_kwargs), **dsr}
    return hyperparams


def _make_sampler(algo: str) -> Callable[..., dict[str, Any]]:
    parts = SPACES[algo]

    def sample(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
        return convert_params(sample_params(trial, parts))

    sample.__name__ = sample.__qualname__ = f"sample_{algo}_params"
    sample.__doc__ = f"rl-zoo3 sampler of {algo}: the search space of {' + '.join(parts)} (SEARCH_SPACE)."
    return sample


#: rl-zoo3 algorithm name -> its sampler, ``sampler(trial, n_actions, n_envs, additional_args) -> hyperparams``.
SAMPLERS: dict[str, Callable[..., dict[str, Any]]] = {algo: _make_sampler(algo) for algo in SPACES}
#: rl-zoo3 algorithm name -> ``converter(trial.params) -> hyperparams``.
CONVERTERS: dict[str, Callable[[Mapping[str, Any]], dict[str, Any]]] = dict.fromkeys(SPACES, convert_params)


def register_samplers(samplers: dict[str, Any], converters: dict[str, Any]) -> None:
    """Add :data:`SAMPLERS` and :data:`CONVERTERS` to rl-zoo3's ``HYPERPARAMS_SAMPLER`` and
    ``HYPERPARAMS_CONVERTER`` (names already there are kept)."""
    from sb3_dsr.zoo.registration import ALGORITHMS

    missing = sorted(set(ALGORITHMS) - set(SAMPLERS))
    if missing:
        raise KeyError(f"No Optuna sampler for {missing}: add the algorithm to sb3_dsr.zoo.samplers.SPACES.")
    for name in ALGORITHMS:
        samplers.setdefault(name, SAMPLERS[name])
        converters.setdefault(name, CONVERTERS[name])
