"""Configuration of the DSR auxiliary loss (paper section III, eq. 6-17, Table A1).

Every choice in which the paper's text and the authors' public code (DMU-XMU/DSR, mode ``"ras+fourier"``)
differ is a named option (docs/algorithms.md has the table and the measurements). The "paper" preset (the
default) follows the equations as written and, where the text is silent, the choice that keeps its stated intent
and trains; the "reference" preset follows the authors' code, minus its windows across episode ends. Modified
copies (``from_preset(name, **overrides)``, ``dataclasses.replace``) are validated, naming the fix.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

__all__ = ["CHOICES", "PRESETS", "DSRConfig"]

#: The allowed values of every string option (the first is the "paper" preset's).
CHOICES: dict[str, tuple[str, ...]] = {
    "distance": ("mse", "smooth_l1"),
    "phase_distance": ("wrapped", "raw"),
    "forward_objective": ("seq", "one_and_seq"),
    "forward_target": ("target_encoder", "online"),
    "overshooting": ("open_loop", "reference"),
    "kl_reduction": ("sum", "mean"),
    "std_parameterization": ("softplus", "sigmoid"),
    "reconstruction": ("nll", "sample_distance"),
    "reconstruction_gradient": ("state_model", "state_model_and_encoder"),
    "reconstruction_latents": ("window", "first"),
    "inverse_input": ("pairs", "window"),
    "adaptive_pi_old": ("previous_actor", "ema_actor", "buffer_action"),
    "adaptive_clip": ("paper", "reference"),
    "adaptive_timing": ("before_actor_update", "after_actor_update"),
    "encoder_update": ("separate", "joint"),
    "critic_target_encoder": ("target", "online"),
}

_INT_FIELDS = {"seq_len": 1, "n_freqs": 2, "minibatches_per_step": 1, "hidden_dim": 1, "dynamics_hidden_dim": 1}
_BOOL_FIELDS = ("use_reward", "use_inverse", "use_forward", "reward_discount_gamma")
#: The real-valued fields but ``lr``: the allowed range as the error message states it, and its test.
_FLOAT_RANGES: dict[str, tuple[str, Callable[[float], bool]]] = {
    **{f"{term}_weight": (">= 0", lambda v: v >= 0) for term in ("reward", "inverse", "forward", "reconstruction")},
    "reward_discount": ("in (0, 1]", lambda v: 0 < v <= 1),
    "adaptive_c": ("> 0 (Table A1: 0.6)", lambda v: v > 0),
    "adaptive_ema_tau": ("in (0, 1]", lambda v: 0 < v <= 1),
    "adaptive_eps": ("in [0, 1)", lambda v: 0 <= v < 1),
    "min_std": ("in (0, 10)", lambda v: 0 < v < 10),
}
#: Options removed since a model zip may have been saved (no preset, YAML, grid or documented experiment set
#: them), with the one value the code still computes.
_REMOVED_OPTIONS: dict[str, Any] = {"adaptive_rho": "mean_of_ratios", "adaptive_per_sample": True}


def _removed_option_error(setting: str, only: str = "") -> ValueError:
    return ValueError(
        f"This DSRConfig was saved with {setting}, an option that is no longer implemented{only} "
        "(docs/algorithms.md lists the removed options). Load it with the sb3-dsr version that saved it."
    )


@dataclass(frozen=True)
class DSRConfig:
    """Options of the DSR auxiliary loss. Defaults are the ``"paper"`` preset.

    The window convention: observations ``o_t .. o_{t+T}`` of one episode, actions ``a_t .. a_{t+T-1}``,
    rewards ``r_t .. r_{t+T-1}`` where ``r_t`` is the reward received for ``a_t`` (the paper's ``r_{t+1}``),
    latents ``z_k = phi(aug(o_k))``. A field's docstring gives the paper's reading first, then the authors'
    code's (the ``"reference"`` preset's, ``PRESETS``).
    """

    # --- sequence and spectrum -------------------------------------------------------------------
    seq_len: int = 3
    """T (Table A1; eq. 7-13): DTFT targets of T actions / T rewards, an overshooting rollout T steps ahead."""
    n_freqs: int = 20
    """k, the number of frequencies ``w = linspace(-pi, pi, k)`` (both ends) of the DTFT targets (eq. 9)."""

    # --- which terms and how much (the weights of eq. 8; the paper uses 1 for each) -----------------
    use_reward: bool = True
    """Ablation switch of the reward term d_rm (eq. 13); off: no head is built and no loss computed."""
    use_inverse: bool = True
    """Ablation switch of the inverse-dynamics term d_im (eq. 11-12)."""
    use_forward: bool = True
    """Ablation switch of the forward-dynamics term f_dm (eq. 14-16): the KL and reconstruction terms."""
    reward_weight: float = 1.0
    """Weight of d_rm in eq. 8."""
    inverse_weight: float = 1.0
    """Weight of d_im in eq. 8."""
    forward_weight: float = 1.0
    """Weight of f_dm in eq. 8: multiplies ``delta * KL + reconstruction_weight * rec``."""
    reconstruction_weight: float = 1.0
    """Weight of the reconstruction term of eq. 15 inside f_dm (0 switches it off)."""

    # --- distances ---------------------------------------------------------------------------------
    distance: str = "mse"
    """``d`` of eq. 8, 12, 13, averaged over a sample's predicted values: ``"mse"`` or ``"smooth_l1"``."""
    phase_distance: str = "wrapped"
    """``d`` of the phase difference ``"wrapped"`` into [-pi, pi), as angles (eq. 12-13 are silent), or ``"raw"``."""

    # --- forward model (eq. 6-8, 14-15) --------------------------------------------------------------
    forward_objective: str = "seq"
    """The KL terms of f_dm: J^seq of eq. 7-8 (the KL at t+T), or J^one of eq. 6 (the KL at t+1) + J^seq."""
    forward_target: str = "target_encoder"
    """``z_bar``, q's input in the KL terms (eq. 6-7): the EMA target encoder's latent, or the ``"online"`` one."""
    overshooting: str = "open_loop"
    """p(z_{t+T} | z_t, a_{t:t+T-1}) of eq. 8: T sampled steps from z_t, or T-1 from the encoded z_{t+1}."""
    kl_reduction: str = "sum"
    """The KL and the NLL over the latent dimensions: summed (the multivariate KL of eq. 8) or averaged."""
    std_parameterization: str = "softplus"
    """Std of p and q: ``min_std + softplus(x)`` (PlaNet's), or ``min_std + (10 - min_std) * sigmoid(x)``."""
    min_std: float = 0.1
    """Smallest std of p and q (PlaNet: 0.1; the authors' code: 1e-4); it bounds the KL and the NLL."""
    reconstruction: str = "nll"
    """The reconstruction term of eq. 15 written out: the Gaussian -log q(z | z), or ``d(sample of q(z), z)``."""
    reconstruction_gradient: str = "state_model"
    """What it trains: q alone ("related to theta", eq. 15; else a constant latent minimises it), or q and phi."""
    reconstruction_latents: str = "window"
    """The latents it reconstructs: z_t .. z_{t+T-1} (the o_{t:t+T-1} of eq. 15), or z_t only."""

    # --- inverse and reward models (eq. 11-13) ---------------------------------------------------
    inverse_input: str = "pairs"
    """Input of F_im (eq. 11): agg(z_{t:t+T-1}, z_{t+1:t+T}) as 2T concatenated latents, or z_t .. z_{t+T}."""
    reward_seq_len: int | None = None
    """Tr, the latents and actions F_rm sees (eq. 13): ``None`` = T, or 4 = T+1; its target is the T rewards'."""
    reward_discount: float = 1.0
    """Rewards times ``reward_discount ** n`` (n = 0 .. T-1) before the DTFT (eq. 13): 1.0, or 0.8."""
    reward_discount_gamma: bool = False
    """Also multiply them by ``gamma ** n`` (the authors' replay buffer does); the paper does not."""

    # --- adaptive factor (eq. 16-17) -------------------------------------------------------------
    adaptive_pi_old: str = "previous_actor"
    """pi_old of eq. 17 at z_t: the actor before its latest update, an EMA of it (``adaptive_ema_tau``), or the
    buffer's a_t. With c = 0.6 all but the last keep delta at 1 + eps (docs/algorithms.md)."""
    adaptive_ema_tau: float = 0.01
    """EMA rate of the ``"ema_actor"`` old policy per actor update (the target critic's rate, DrQ: 0.01)."""
    adaptive_c: float = 0.6
    """c of eq. 17, the "scaling hyperparameter" (Table A1: 0.6; the authors' code: 0.06)."""
    adaptive_eps: float = 0.2
    """epsilon of eq. 16 (the paper gives none; PPO's customary clip range). Note min(rho, clip(rho, 1-eps,
    1+eps)) = min(rho, 1+eps)."""
    adaptive_clip: str = "paper"
    """delta = min(rho, clip(rho, 1-eps, 1+eps)) (eq. 16), or each ratio clamped to [0, 1.5] before the mean."""
    adaptive_timing: str = "before_actor_update"
    """delta before the actor's update, on the DSR loss's latents, or after it (needs ``"separate"`` updates)."""

    # --- how the encoder is updated ---------------------------------------------------------------
    encoder_update: str = "separate"
    """The DSR step after the actor-critic's (Algorithm 1), or one backward of both losses (``DrQDSR``)."""
    critic_target_encoder: str = "target"
    """Encoder of the critic's Bellman target: the EMA target critic's (DrQ), or the online one, without gradient."""
    encoder_tanh: bool | None = None
    """Squash the latent with tanh: ``None`` keeps the policy's setting (DrQ's: True); False, the authors' code."""

    # --- update schedule and sizes ---------------------------------------------------------------
    minibatches_per_step: int = 1
    """Critic + actor + DSR updates per gradient step (Algorithm 1: 1; the authors' code: 2; ``DrQDSR.train``)."""
    hidden_dim: int = 512
    """Hidden width of the Fourier heads F_im and F_rm (Linear -> LayerNorm -> ReLU -> Linear)."""
    dynamics_hidden_dim: int = 1024
    """Hidden width of the Gaussian transition p(z'|z,a) and state model q(z) (eq. 14-15)."""
    lr: float | None = None
    """Learning rate of ``DrQDSR.dsr_optimizer``; ``None`` = the algorithm's rate and schedule (Table A1: 5e-4)."""

    # ------------------------------------------------------------------------------------------------
    def __post_init__(self) -> None:
        for name, low in _INT_FIELDS.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError(f"DSRConfig.{name} must be an int, got {value!r} ({type(value).__name__})")
            if value < low:
                raise ValueError(f"DSRConfig.{name} must be >= {low}, got {value}")
        for name in _BOOL_FIELDS:
            value = getattr(self, name)
            if not isinstance(value, bool):
                raise TypeError(f"DSRConfig.{name} must be True or False, got {value!r}")
        if self.encoder_tanh is not None and not isinstance(self.encoder_tanh, bool):
            raise TypeError(f"DSRConfig.encoder_tanh must be None, True or False, got {self.encoder_tanh!r}")
        for name, (allowed, ok) in _FLOAT_RANGES.items():
            value = self._as_float(name)
            if not ok(value):
                raise ValueError(f"DSRConfig.{name} must be {allowed}, got {value}")
        for name, choices in CHOICES.items():
            value = getattr(self, name)
            if value not in choices:
                raise ValueError(f"DSRConfig.{name} must be one of {list(choices)}, got {value!r}")
        value = self.reward_seq_len
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise ValueError(f"DSRConfig.reward_seq_len must be None (= seq_len) or an int >= 1, got {value!r}")
        if self.lr is not None and self._as_float("lr") <= 0:
            raise ValueError(f"DSRConfig.lr must be None (use the algorithm's) or > 0, got {self.lr}")
        self._check_combinations()

    def _check_combinations(self) -> None:
        """Refuse option combinations that cannot be computed, naming the fix."""
        if not (self.use_reward or self.use_inverse or self.use_forward):
            raise ValueError(
                "DSRConfig: use_reward, use_inverse and use_forward are all False, so there is no DSR loss; "
                "enable at least one, or train plain DrQ instead"
            )
        if self.use_forward and self.seq_len < 2:
            raise ValueError(
                f"DSRConfig.seq_len must be >= 2 with use_forward=True (the overshooting term predicts t+T from t, "
                f"T > 1); got seq_len={self.seq_len}. Raise seq_len or pass use_forward=False"
            )
        if self.adaptive_timing == "after_actor_update" and self.encoder_update == "joint":
            raise ValueError(
                "DSRConfig: adaptive_timing='after_actor_update' needs delta after the actor's update, but with "
                "encoder_update='joint' the DSR loss is part of the critic's backward, before the actor's "
                "update; use encoder_update='separate' or adaptive_timing='before_actor_update'"
            )

    def _as_float(self, name: str) -> float:
        """Check that field ``name`` is a finite real number and store it as a float."""
        value = getattr(self, name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            hint = " (YAML reads '5e-4' as a string: write 5.0e-4)" if isinstance(value, str) else ""
            raise TypeError(f"DSRConfig.{name} must be a number, got {value!r} ({type(value).__name__}){hint}")
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"DSRConfig.{name} must be finite, got {value}")
        object.__setattr__(self, name, value)
        return value

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Unpickle (a model zip's ``dsr_config``), also one saved before options were removed: a removed option
        at the value every run used is dropped, any other value is refused, naming it."""
        state = dict(state)
        for name, kept in _REMOVED_OPTIONS.items():
            value = state.pop(name, kept)
            if value != kept:
                raise _removed_option_error(f"{name}={value!r}", f" (only {name}={kept!r} is)")
        if state.get("forward_objective") == "one":
            raise _removed_option_error("forward_objective='one'")
        self.__dict__.update(state)

    # --- derived sizes -------------------------------------------------------------------------
    @property
    def effective_reward_seq_len(self) -> int:
        """Tr: the number of latents and actions the reward model sees (``reward_seq_len`` or T)."""
        return self.seq_len if self.reward_seq_len is None else self.reward_seq_len

    @property
    def window_length(self) -> int:
        """Number of transitions (actions, rewards) a sampled window must hold: max(T, Tr)."""
        return max(self.seq_len, self.effective_reward_seq_len)

    @property
    def n_latents(self) -> int:
        """Number of online latents ``compute_loss`` reads, z_t .. z_{t+n_latents-1}: max(T+1, Tr)."""
        return max(self.seq_len + 1, self.effective_reward_seq_len)

    @property
    def kl_steps(self) -> tuple[int, ...]:
        """The window positions whose latent the KL terms compare against (1 and/or T), in order."""
        if not self.use_forward:
            return ()
        return (1, self.seq_len) if self.forward_objective == "one_and_seq" else (self.seq_len,)

    @property
    def target_positions(self) -> tuple[int, ...]:
        """Window positions that the target encoder must encode for the KL terms (empty for ``"online"``)."""
        return self.kl_steps if self.forward_target == "target_encoder" else ()

    # --- construction --------------------------------------------------------------------------
    @classmethod
    def from_preset(cls, name: str = "paper", **overrides: Any) -> DSRConfig:
        """Build the configuration of preset ``name`` (see ``PRESETS``) with ``overrides`` applied."""
        if name not in PRESETS:
            raise ValueError(f"Unknown DSR preset {name!r}; valid presets: {sorted(PRESETS)}")
        _check_field_names(overrides, f"DSRConfig.from_preset({name!r}, ...)")
        return cls(**{**PRESETS[name], **overrides})

    @classmethod
    def coerce(cls, value: DSRConfig | Mapping[str, Any] | str | None) -> DSRConfig:
        """A ``DSRConfig`` from what a user or an rl-zoo3 YAML gives: ``None`` (the paper preset), a preset name,
        a dict of fields with an optional ``"preset"`` key, or a ``DSRConfig`` (returned as is)."""
        if value is None:
            return cls.from_preset("paper")
        if isinstance(value, DSRConfig):
            return value
        if isinstance(value, str):
            return cls.from_preset(value)
        if isinstance(value, Mapping):
            options = dict(value)
            return cls.from_preset(options.pop("preset", "paper"), **options)
        raise TypeError(
            f"A DSR configuration must be a DSRConfig, a preset name {sorted(PRESETS)}, a dict of fields "
            f"or None; got {type(value).__name__}"
        )

    def to_dict(self) -> dict[str, Any]:
        """All fields as a plain dict (for logging and for saving with a model)."""
        return dataclasses.asdict(self)


def _check_field_names(options: Mapping[str, Any], where: str) -> None:
    valid = [f.name for f in fields(DSRConfig)]
    for key in options:
        if key not in valid:
            close = difflib.get_close_matches(key, valid, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"{where}: unknown DSR option {key!r}.{hint} Valid options: {valid}")


#: The named presets. "paper" is the dataclass's defaults; "reference" changes exactly the fields below.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "reference": {
        "distance": "smooth_l1",
        "phase_distance": "raw",
        "forward_objective": "one_and_seq",
        "forward_target": "online",
        "overshooting": "reference",
        "kl_reduction": "mean",
        "std_parameterization": "sigmoid",
        "min_std": 1e-4,
        "reconstruction": "sample_distance",
        "reconstruction_gradient": "state_model_and_encoder",
        "reconstruction_latents": "first",
        "inverse_input": "window",
        "reward_seq_len": 4,
        "reward_discount": 0.8,
        "reward_discount_gamma": True,
        "adaptive_pi_old": "buffer_action",
        "adaptive_c": 0.06,
        "adaptive_clip": "reference",
        "adaptive_timing": "after_actor_update",
        "critic_target_encoder": "online",
        "encoder_tanh": False,
        "minibatches_per_step": 2,
    },
}

# Keep the field list honest: every preset key must be a field.
for _name, _options in PRESETS.items():
    _check_field_names(_options, f"PRESETS[{_name!r}]")
del _name, _options
