"""Configuration of the DSR auxiliary loss (paper section III, eq. 6-17, Table A1).

Every choice in which the paper's text and the authors' public code (DMU-XMU/DSR, mode ``"ras+fourier"``)
differ is a named option, so that both readings can be run and compared:

- ``DSRConfig.from_preset("paper")`` (the default) follows the equations as written; where the text is
  silent (a reduction, a stop-gradient, a parameterisation) it takes the choice that keeps the paper's stated
  intent and trains, and each such field's docstring says so (docs/algorithms.md has the measurements);
- ``DSRConfig.from_preset("reference")`` follows the authors' code, minus its episode-boundary bug (its
  windows run across episode ends; ours never do).

The configuration is a frozen dataclass: build a modified copy with ``DSRConfig.from_preset(name, **overrides)``
or ``dataclasses.replace(config, field=value)``; both validate the values and refuse combinations that cannot
be computed, naming the fix.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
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

_INT_FIELDS: dict[str, int] = {  # field -> smallest allowed value
    "seq_len": 1,
    "n_freqs": 2,
    "minibatches_per_step": 1,
    "hidden_dim": 1,
    "dynamics_hidden_dim": 1,
}
_WEIGHT_FIELDS = ("reward_weight", "inverse_weight", "forward_weight", "reconstruction_weight")
_BOOL_FIELDS = ("use_reward", "use_inverse", "use_forward", "reward_discount_gamma")
#: Options removed since a model zip may have been saved (no preset, YAML, grid or documented experiment set
#: them), with the one value the code still computes.
_REMOVED_OPTIONS: dict[str, Any] = {"adaptive_rho": "mean_of_ratios", "adaptive_per_sample": True}


@dataclass(frozen=True)
class DSRConfig:
    """Options of the DSR auxiliary loss. Defaults are the ``"paper"`` preset.

    The window convention: observations ``o_t .. o_{t+T}`` of one episode, actions ``a_t .. a_{t+T-1}``,
    rewards ``r_t .. r_{t+T-1}`` where ``r_t`` is the reward received for ``a_t`` (the paper's ``r_{t+1}``),
    latents ``z_k = phi(aug(o_k))``.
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
    """``d`` of eq. 8, 12, 13: ``"mse"`` (the paper's text) or ``"smooth_l1"`` (the authors' code), averaged
    over the predicted values of a sample."""

    phase_distance: str = "wrapped"
    """How ``d`` compares DTFT phases (eq. 12-13). ``"wrapped"``: ``d`` of the angle difference wrapped into
    [-pi, pi), so that phases near +pi and -pi are close, as angles are; ``"raw"``: ``d`` of the raw
    difference (the authors' code). The paper is silent; on raw angles the phase error of any prediction stays
    near the variance of a uniform angle (pi^2 / 3), so the inverse head cannot beat a constant: the paper
    preset takes the wrapped difference, which keeps eq. 12's intent (predict the phase)."""

    # --- forward model (eq. 6-8, 14-15) --------------------------------------------------------------
    forward_objective: str = "seq"
    """Which KL terms f_dm holds. ``"seq"``: eq. 8 / J^seq of eq. 7, the single latent-overshooting KL at t+T.
    ``"one_and_seq"``: J^one of eq. 6 (the one-step KL at t+1) and J^seq, summed (the authors' code)."""

    forward_target: str = "target_encoder"
    """Input of the state model q in every KL term (``z_bar`` of eq. 6-7). ``"target_encoder"`` (the paper:
    a frozen, bootstrapped encoding): the EMA target encoder's encoding of o_{t+1} / o_{t+T}, without
    gradient. ``"online"`` (the authors' code): the online encoding, with gradient."""

    overshooting: str = "open_loop"
    """How the multi-step prediction p(z_{t+T} | z_t, a_{t:t+T-1}) of eq. 8 is formed.
    ``"open_loop"`` (the paper): roll the transition model T steps from z_t, sampling (rsample) every
    intermediate latent, and compare its distribution at t+T with q(z_{t+T}).
    ``"reference"`` (the authors' code): roll T-1 steps from the encoded z_{t+1} instead (for T=3: sample
    z_{t+2} ~ p(. | z_{t+1}, a_{t+1}), then p(z_{t+3} | z_{t+2}, a_{t+2})) and compare at t+T."""

    kl_reduction: str = "sum"
    """How terms over the latent dimensions (the KL of the diagonal Gaussians and the reconstruction NLL)
    are reduced: ``"sum"`` (the KL of the multivariate Gaussians, as eq. 8 writes it) or ``"mean"`` (the
    authors' code averages over the latent dimensions, a factor latent_dim smaller)."""

    std_parameterization: str = "softplus"
    """Standard deviation of the Gaussian models p and q. ``"softplus"``: ``min_std + softplus(x)`` (the form
    of PlaNet, whose latent overshooting eq. 14-15 adopts; the paper gives none); ``"sigmoid"``:
    ``min_std + (10 - min_std) * sigmoid(x)`` (the authors' code, with min_std = 1e-4: it starts near 5)."""

    min_std: float = 0.1
    """Smallest standard deviation of p and q (PlaNet: 0.1; the authors' code: 1e-4). It bounds the KL and
    the NLL from above and below."""

    reconstruction: str = "nll"
    """The reconstruction term of eq. 15, ``log q_theta(o_{t:t+T-1}, a_{t:t+T-1})``, written out.
    ``"nll"``: the Gaussian negative log-likelihood of the latents under the state model, -log q(z | z);
    ``"sample_distance"``: ``d(sample of q(z), z)`` (the authors' code)."""

    reconstruction_gradient: str = "state_model"
    """What the reconstruction term trains. ``"state_model"``: only q (its input and target latents are
    detached), as eq. 15 calls it "a reconstruction loss term related to theta"; without this the encoder can
    minimise it with a constant latent. ``"state_model_and_encoder"``: gradients also reach the encoder
    through both sides (the authors' code)."""

    reconstruction_latents: str = "window"
    """Which latents the reconstruction term is applied to: ``"window"`` (z_t .. z_{t+T-1}, the observations
    o_{t:t+T-1} eq. 15 conditions on) or ``"first"`` (z_t only, the authors' code)."""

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

    reward_discount_gamma: bool = False
    """Also multiply the rewards by ``gamma ** n`` before the DTFT (the authors' replay buffer does, on top of
    ``reward_discount``); the paper does not."""

    # --- adaptive factor (eq. 16-17) -------------------------------------------------------------
    adaptive_pi_old: str = "previous_actor"
    """pi_old of eq. 17, the "old policy" pi_theta that the current pi_{theta + Delta theta} is compared with
    (deterministic actions at the same z_t). ``"previous_actor"``: the actor before its latest update (eq. 17 as
    written, Delta theta being one update); ``"ema_actor"``: an exponential moving average of the actor's weights
    (rate ``adaptive_ema_tau``), so that Delta theta is the policy's recent drift; ``"buffer_action"``: the stored
    action a_t (the authors' code). Measured on DistractingDMC (docs/algorithms.md), with c = 0.6 every reading
    but the authors' keeps delta at 1 + eps after the first updates: one Adam step moves the mean action by about
    0.01, so rho is far above 1."""

    adaptive_ema_tau: float = 0.01
    """EMA rate of the ``"ema_actor"`` old policy per actor update (the target critic's rate, DrQ: 0.01)."""

    adaptive_c: float = 0.6
    """c of eq. 17, the "scaling hyperparameter" (Table A1: 0.6; the authors' code: 0.06)."""

    adaptive_eps: float = 0.2
    """epsilon of eq. 16. The paper gives no value; 0.2 is our choice (PPO's customary clip range, which the
    min/clip form mirrors). Note that min(rho, clip(rho, 1-eps, 1+eps)) = min(rho, 1+eps)."""

    adaptive_clip: str = "paper"
    """``"paper"``: delta = min(rho, clip(rho, 1-eps, 1+eps)) (eq. 16). ``"reference"``: every ratio
    |c / (pi_new - pi_old)| is clamped to [0, 1.5] before the mean over action dimensions (the authors' code)."""

    adaptive_timing: str = "before_actor_update"
    """When delta is computed, on the latent z_t of each window's start. ``"before_actor_update"``: before this
    step's actor update (pi_new = the current actor), on the latents of the DSR loss (the step's shared pass with
    ``encoder_update="joint"``); ``"after_actor_update"``: after it, on the DSR pass's freshly shifted encodings
    (the authors' code; needs ``encoder_update="separate"``)."""

    # --- how the encoder is updated ---------------------------------------------------------------
    encoder_update: str = "separate"
    """How the encoder's two losses are stepped. ``"separate"`` (Algorithm 1, lines 14-15: "Train the
    Actor-Critic", then "Train the auxiliary task"; the authors' code keeps two Adam optimizers on the encoder):
    the critic's update (critic optimizer: encoder and Q heads), the actor's, then the DSR loss on freshly
    shifted window encodings through the updated encoder, stepped by the DSR optimizer, which owns the DSR heads
    and the encoder with Adam state of its own. ``"joint"``: one backward of critic loss + DSR loss through shared
    encoder passes, one step of the critic optimizer (encoder and Q heads) and of the DSR optimizer (heads
    only): cheaper, but not the order Algorithm 1 gives."""

    critic_target_encoder: str = "target"
    """Encoder of the critic's Bellman target: ``"target"`` (DrQ: the EMA target critic's own encoder) or
    ``"online"`` (the authors' code: the online encoder, without gradient, with the EMA Q heads)."""

    encoder_tanh: bool | None = None
    """Squash the encoder's latent with tanh. ``None`` keeps the policy's setting (DrQ's encoder has tanh);
    ``False`` builds it without (the authors' code)."""

    # --- update schedule and sizes ---------------------------------------------------------------
    minibatches_per_step: int = 1
    """Number of critic + actor + DSR updates per gradient step (Algorithm 1: 1; the authors' code: 2). All of
    them see one gradient-step count, as in the authors' loop: with 2, the actor and the target (due every 2
    steps) are updated twice on even steps and not on odd ones (``DrQDSR.train`` explains it)."""

    hidden_dim: int = 512
    """Hidden width of the Fourier heads F_im and F_rm (Linear -> LayerNorm -> ReLU -> Linear)."""

    dynamics_hidden_dim: int = 1024
    """Hidden width of the Gaussian transition p(z'|z,a) and state model q(z) (eq. 14-15)."""

    lr: float | None = None
    """Learning rate of the DSR optimizer (the DSR heads, and with ``encoder_update="separate"`` the encoder's
    auxiliary step); ``None`` = the algorithm's learning rate and schedule (Table A1: 5e-4; the authors' code:
    5e-4 for heads and encoder)."""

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
        ema_tau = self._as_float("adaptive_ema_tau")
        if not 0.0 < ema_tau <= 1.0:
            raise ValueError(f"DSRConfig.adaptive_ema_tau must be in (0, 1], got {ema_tau}")
        eps = self._as_float("adaptive_eps")
        if not 0.0 <= eps < 1.0:
            raise ValueError(f"DSRConfig.adaptive_eps must be in [0, 1), got {eps}")
        min_std = self._as_float("min_std")
        if not 0.0 < min_std < 10.0:
            raise ValueError(f"DSRConfig.min_std must be in (0, 10), got {min_std}")
        if self.lr is not None:
            lr = self._as_float("lr")
            if lr <= 0:
                raise ValueError(f"DSRConfig.lr must be None (use the algorithm's) or > 0, got {lr}")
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
                raise ValueError(
                    f"This DSRConfig was saved with {name}={value!r}, an option that is no longer "
                    f"implemented (only {name}={kept!r} is: docs/algorithms.md lists the removed options). Load it "
                    "with the sb3-dsr version that saved it."
                )
        if state.get("forward_objective") == "one":
            raise ValueError(
                "This DSRConfig was saved with forward_objective='one', which is no longer implemented "
                "(docs/algorithms.md lists the removed options). Load it with the sb3-dsr version that saved it."
            )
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
