"""Configuration of the DSR auxiliary loss (paper section III, eq. 7-17, Table A1).

Every choice in which the paper's text and the authors' public code (DMU-XMU/DSR, mode ``"ras+fourier"``)
differ is a named option, so that both readings can be run and compared:

- ``DSRConfig.from_preset("paper")`` (the default) follows the equations as written;
- ``DSRConfig.from_preset("reference")`` follows the authors' code, minus its episode-boundary bug
  (its windows run across episode ends; ours never do: that is the replay buffer's job).

The configuration is a frozen dataclass: build a modified copy with ``DSRConfig.from_preset(name, **overrides)``
or ``dataclasses.replace(config, field=value)``; both validate the values.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

__all__ = ["DSRConfig", "PRESETS", "CHOICES"]

#: The allowed values of every string option.
CHOICES: dict[str, tuple[str, ...]] = {
    "forward_objective": ("seq", "one"),
    "distance": ("mse", "smooth_l1"),
    "forward_target": ("target_encoder", "online"),
    "overshooting": ("open_loop", "reference"),
    "inverse_input": ("pairs", "window"),
    "reconstruction_latents": ("window", "first"),
    "kl_reduction": ("sum", "mean"),
    "adaptive_pi_old": ("previous_actor", "buffer_action"),
    "adaptive_clip": ("paper", "reference"),
}

_INT_FIELDS: dict[str, int] = {  # field -> smallest allowed value
    "seq_len": 1,
    "n_freqs": 2,
    "minibatches_per_step": 1,
    "hidden_dim": 1,
    "dynamics_hidden_dim": 1,
}
_WEIGHT_FIELDS = ("reward_weight", "inverse_weight", "forward_weight", "reconstruction_weight")
_BOOL_FIELDS = ("use_reward", "use_inverse", "use_forward", "adaptive_per_sample")


@dataclass(frozen=True)
class DSRConfig:
    """Options of the DSR auxiliary loss. Defaults are the ``"paper"`` preset.

    The window convention (SPEC section 3): observations ``o_t .. o_{t+T}`` of one episode, actions
    ``a_t .. a_{t+T-1}``, rewards ``r_t .. r_{t+T-1}`` where ``r_t`` is the reward received for ``a_t``
    (the paper's ``r_{t+1}``), latents ``z_k = phi(aug(o_k))``.
    """

    # --- sequence and spectrum -------------------------------------------------------------------
    seq_len: int = 3
    """T, the "element sequence length" (Table A1; eq. 7-13): the inverse and reward targets are DTFTs of
    T actions / T rewards and the overshooting rollout goes T steps ahead."""

    n_freqs: int = 20
    """k, the number of frequencies ``w = linspace(-pi, pi, k)`` (both ends) of the DTFT targets (eq. 9)."""

    # --- which terms and how much ----------------------------------------------------------------
    use_reward: bool = True
    """Ablation switch for the reward term d_rm (eq. 13). Off: no head is built and no loss computed."""

    use_inverse: bool = True
    """Ablation switch for the inverse-dynamics term d_im (eq. 11-12)."""

    use_forward: bool = True
    """Ablation switch for the forward-dynamics term f_dm (eq. 14-16): the KL terms and the
    reconstruction term."""

    reward_weight: float = 1.0
    """Weight of d_rm in eq. 8 (the paper uses 1)."""

    inverse_weight: float = 1.0
    """Weight of d_im in eq. 8 (the paper uses 1)."""

    forward_weight: float = 1.0
    """Weight of f_dm in eq. 8 (the paper uses 1): multiplies ``delta * KL + reconstruction_weight * rec``."""

    reconstruction_weight: float = 1.0
    """Weight of the reconstruction term of eq. 15 inside f_dm (0 switches it off)."""

    # --- distances ---------------------------------------------------------------------------------
    distance: str = "mse"
    """``d`` of eq. 8, 12, 13 (and of the reconstruction term): ``"mse"`` (the paper's text) or
    ``"smooth_l1"`` (the authors' code), both with mean reduction."""

    # --- forward model (eq. 7, 14-15) ----------------------------------------------------------------
    forward_objective: str = "seq"
    """``"seq"``: J^seq (eq. 7, 8): the one-step KL at t+1 plus the latent-overshooting KL at t+T.
    ``"one"``: J^one (eq. 6): the one-step KL only; the overshooting term is not computed."""

    forward_target: str = "target_encoder"
    """Where the latent that the last KL term compares against comes from (``z_bar`` of eq. 6-7):
    ``"target_encoder"`` (the paper: a frozen, bootstrapped encoding; the algorithm passes the target
    encoder's encoding of o_{t+T}, or of o_{t+1} for ``forward_objective="one"``) or ``"online"`` (the
    authors' code: the online encoding with gradient, taken from the window)."""

    overshooting: str = "open_loop"
    """How the multi-step prediction p(z_{t+T} | z_t, a_{t:t+T-1}) of eq. 8 is formed.
    ``"open_loop"`` (the paper): roll the transition model T steps from z_t, sampling (rsample) every
    intermediate latent, and compare its distribution at t+T with q(z_{t+T}).
    ``"reference"`` (the authors' code): roll T-1 steps from the encoded z_{t+1} instead (for T=3: sample
    z_{t+2} ~ p(. | z_{t+1}, a_{t+1}), then p(z_{t+3} | z_{t+2}, a_{t+2})) and compare at t+T."""

    kl_reduction: str = "sum"
    """How the per-dimension KL of the diagonal Gaussians is reduced over the latent dimensions:
    ``"sum"`` (the KL of the multivariate Gaussian, the paper) or ``"mean"`` (the authors' code averages
    over the latent dimensions, a factor latent_dim smaller)."""

    reconstruction_latents: str = "window"
    """Which latents the eq. 15 reconstruction term is applied to: ``"window"`` (z_t .. z_{t+T-1}, the
    observations o_{t:t+T-1} the term conditions on) or ``"first"`` (z_t only, the authors' code)."""

    # --- inverse and reward models (eq. 11-13) ---------------------------------------------------
    inverse_input: str = "pairs"
    """Input of the inverse Fourier model F_im (eq. 11): ``"pairs"`` = agg(z_{t:t+T-1}, z_{t+1:t+T}) as the
    concatenation of both sequences (2T latents) or ``"window"`` = the concatenation of z_t .. z_{t+T}
    (T+1 latents, the authors' code)."""

    reward_seq_len: int | None = None
    """How many latents and actions the reward Fourier model F_rm sees (eq. 13): ``None`` = T
    (z_{t:t+T-1}, a_{t:t+T-1}, the paper); the authors' code uses T+1 = 4. Its target is always the DTFT of
    the T rewards r_t .. r_{t+T-1}."""

    reward_discount: float = 1.0
    """Rewards are multiplied by ``reward_discount ** n`` (n = 0 .. T-1) before the DTFT (eq. 13): 1.0 in the
    paper, 0.8 in the authors' code."""

    # --- adaptive factor (eq. 16-17) -------------------------------------------------------------
    adaptive_pi_old: str = "previous_actor"
    """pi_old of eq. 17: ``"previous_actor"`` (the deterministic action of the actor before its latest
    update, the paper's pi_theta) or ``"buffer_action"`` (the stored action a_t, the authors' code)."""

    adaptive_c: float = 0.6
    """c of eq. 17, the "scaling hyperparameter" (Table A1: 0.6; the authors' code: 0.06)."""

    adaptive_eps: float = 0.2
    """epsilon of eq. 16. The paper gives no value; 0.2 is our choice (PPO's customary clip range, which the
    min/clip form mirrors). Note that min(rho, clip(rho, 1-eps, 1+eps)) = min(rho, 1+eps)."""

    adaptive_clip: str = "paper"
    """``"paper"``: delta = min(rho, clip(rho, 1-eps, 1+eps)) with rho the mean of |c / (pi_new - pi_old)|
    (eq. 16-17). ``"reference"``: every |c / (pi_new - pi_old)| is clamped to [0, 1.5] before the mean (the
    authors' code)."""

    adaptive_per_sample: bool = False
    """``False``: one delta for the batch (mean over batch and action dimensions). ``True``: one delta per
    sample (mean over action dimensions only, weighting that sample's KL; the authors' code)."""

    # --- update schedule and sizes ---------------------------------------------------------------
    minibatches_per_step: int = 1
    """Number of critic + actor + DSR updates per gradient step (Algorithm 1: 1; the authors' code: 2)."""

    hidden_dim: int = 512
    """Hidden width of the Fourier heads F_im and F_rm (Linear -> LayerNorm -> ReLU -> Linear)."""

    dynamics_hidden_dim: int = 1024
    """Hidden width of the Gaussian transition p(z'|z,a) and state model q(z) (eq. 14-15)."""

    lr: float | None = None
    """Adam learning rate of the DSR heads; ``None`` = the algorithm's learning rate (Table A1: 5e-4)."""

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
        for name in _WEIGHT_FIELDS:
            value = self._as_float(name)
            if value < 0:
                raise ValueError(f"DSRConfig.{name} must be >= 0, got {value}")
        for name, choices in CHOICES.items():
            value = getattr(self, name)
            if value not in choices:
                raise ValueError(f"DSRConfig.{name} must be one of {list(choices)}, got {value!r}")

        if self.reward_seq_len is not None:
            value = self.reward_seq_len
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"DSRConfig.reward_seq_len must be None (= seq_len) or an int >= 1, got {value!r}")
        discount = self._as_float("reward_discount")
        if not 0.0 < discount <= 1.0:
            raise ValueError(f"DSRConfig.reward_discount must be in (0, 1], got {discount}")
        c = self._as_float("adaptive_c")
        if c <= 0:
            raise ValueError(f"DSRConfig.adaptive_c must be > 0 (Table A1: 0.6), got {c}")
        eps = self._as_float("adaptive_eps")
        if not 0.0 <= eps < 1.0:
            raise ValueError(f"DSRConfig.adaptive_eps must be in [0, 1), got {eps}")
        if self.lr is not None:
            lr = self._as_float("lr")
            if lr <= 0:
                raise ValueError(f"DSRConfig.lr must be None (use the algorithm's) or > 0, got {lr}")

        if not (self.use_reward or self.use_inverse or self.use_forward):
            raise ValueError(
                "DSRConfig: use_reward, use_inverse and use_forward are all False, so there is no DSR loss; "
                "enable at least one, or train plain DrQ instead"
            )
        if self.use_forward and self.forward_objective == "seq" and self.seq_len < 2:
            raise ValueError(
                "DSRConfig.seq_len must be >= 2 with forward_objective='seq' (the overshooting term predicts "
                f"t+T from t, T > 1); got seq_len={self.seq_len}. Use forward_objective='one' for T=1"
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
        """Number of online latents ``compute_loss`` expects, z_t .. z_{t+n_latents-1}: max(T+1, Tr).

        This can be one fewer than the window's ``window_length + 1`` observations (reference preset:
        Tr = T+1 = 4 latents, 4 transitions): encode only the first ``n_latents`` observations.
        """
        return max(self.seq_len + 1, self.effective_reward_seq_len)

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
        """Turn what a user or an rl-zoo3 YAML file gives into a ``DSRConfig``.

        ``None`` -> the paper preset; a preset name; a mapping of fields with an optional ``"preset"`` key
        (e.g. ``{"preset": "reference", "distance": "mse"}``); or a ``DSRConfig`` (returned as is).
        """
        if value is None:
            return cls.from_preset("paper")
        if isinstance(value, DSRConfig):
            return value
        if isinstance(value, str):
            return cls.from_preset(value)
        if isinstance(value, Mapping):
            options = dict(value)
            preset = options.pop("preset", "paper")
            return cls.from_preset(preset, **options)
        raise TypeError(
            f"A DSR configuration must be a DSRConfig, a preset name {sorted(PRESETS)}, a dict of fields "
            f"or None; got {type(value).__name__}"
        )

    def to_dict(self) -> dict[str, Any]:
        """All fields as a plain dict (for logging and for saving with a model)."""
        return dataclasses.asdict(self)

    def differences(self, other: DSRConfig) -> dict[str, tuple[Any, Any]]:
        """The fields whose values differ between ``self`` and ``other``: ``{name: (self's, other's)}``."""
        mine, theirs = self.to_dict(), other.to_dict()
        return {key: (mine[key], theirs[key]) for key in mine if mine[key] != theirs[key]}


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
        "forward_target": "online",
        "overshooting": "reference",
        "kl_reduction": "mean",
        "reconstruction_latents": "first",
        "inverse_input": "window",
        "reward_seq_len": 4,
        "reward_discount": 0.8,
        "adaptive_pi_old": "buffer_action",
        "adaptive_c": 0.06,
        "adaptive_clip": "reference",
        "adaptive_per_sample": True,
        "minibatches_per_step": 2,
    },
}

# Keep the field list honest: every preset key must be a field.
for _name, _options in PRESETS.items():
    _check_field_names(_options, f"PRESETS[{_name!r}]")
del _name, _options
