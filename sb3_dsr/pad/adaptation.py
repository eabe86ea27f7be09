"""Policy adaptation during deployment (PAD): the shared layers follow the self-supervised loss at test time.

As PAD's ``src/eval.py`` (docs/baselines.md), behind SB3's ``predict``: any evaluator that passes ``episode_start``
(``evaluate_policy``, ``EvalCallback``, ``rl_zoo3.enjoy``) adapts. Seeing o_{t+1}, :class:`PolicyAdapter` first
takes an inverse-dynamics step on 32 augmented copies of (o_t, a_t, o_{t+1}), then acts (PAD's order), on a copy
of the policy per environment: the model, its saved weights and its replay buffer are never touched.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_dsr.drq.drq import step

if TYPE_CHECKING:
    from torch import nn

    from sb3_dsr.drq.policies import DrQPolicy
    from sb3_dsr.pad.heads import InverseDynamicsHead

__all__ = [
    "ADAPTATION_DEFAULTS",
    "RESETS",
    "SelfSupervisedModel",
    "AdaptationEvalMixin",
    "AdaptingEvalCallback",
    "PolicyAdapter",
    "check_adaptation_kwargs",
    "evaluate_with_adaptation",
    "require_self_supervised_head",
]

#: The choices of :class:`PolicyAdapter`'s ``reset`` and ``optimizer_state``, and its options' defaults (PAD's).
RESETS = ("episode", "never")
OPTIMIZER_STATES = ("training", "fresh")
ADAPTATION_DEFAULTS: dict[str, Any] = dict(
    batch_size=32, gradient_steps=1, lr=None, reset="episode", adapt_ss_head=False, optimizer_state="training"
)


class SelfSupervisedModel(Protocol):
    """What the adaptation needs of a model (:class:`~sb3_dsr.pad.pad.PAD` is one); a protocol, not the PAD class,
    so that this module stays below ``pad.py``, which builds its adapters from it."""

    policy: DrQPolicy
    ss_head: InverseDynamicsHead
    ss_optimizer: th.optim.Optimizer

    def shared_parameters(self, encoder: nn.Module) -> list[nn.Parameter]: ...

    def ss_param_groups(self, encoder: nn.Module, head: InverseDynamicsHead) -> list[dict[str, Any]]: ...

    def augment(self, observations: th.Tensor, n_copies: int) -> th.Tensor: ...

    def self_supervised_loss(
        self,
        observations: th.Tensor,
        next_observations: th.Tensor,
        actions: th.Tensor,
        encoder: nn.Module | None = None,
        head: InverseDynamicsHead | None = None,
    ) -> th.Tensor: ...

    def adapter(self, **adaptation_kwargs: Any) -> PolicyAdapter: ...


def require_self_supervised_head(model: Any, what: str = "Policy adaptation during deployment") -> None:
    """Refuse a model without a self-supervised head, naming the algorithm and what to do instead."""
    if not hasattr(model, "self_supervised_loss") or getattr(model, "ss_head", None) is None:
        name = type(model).__name__
        raise TypeError(
            f"{what} needs a self-supervised head whose loss it follows at test time, and {name} has none. "
            f"Train sb3_dsr.PAD (its inverse-dynamics head shares the encoder's convolutions), or evaluate the "
            f"{name} model without adaptation (stable_baselines3.common.evaluation.evaluate_policy, or adapt=False)."
        )


def check_adaptation_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    """``ADAPTATION_DEFAULTS`` updated by ``kwargs``, each option checked (the error names it and its range)."""
    unknown = sorted(set(kwargs) - set(ADAPTATION_DEFAULTS))
    if unknown:
        raise ValueError(f"unknown adaptation option(s) {unknown}: choose from {sorted(ADAPTATION_DEFAULTS)}")
    options = {**ADAPTATION_DEFAULTS, **kwargs}
    if int(options["batch_size"]) < 1 or int(options["gradient_steps"]) < 1:
        raise ValueError(
            f"adaptation batch_size and gradient_steps must be >= 1, got {options['batch_size']} and "
            f"{options['gradient_steps']} (PAD: 32 augmented copies, 1 step per transition)"
        )
    if options["lr"] is not None and float(options["lr"]) <= 0:
        raise ValueError(f"adaptation lr must be > 0 or None (the trained optimiser's), got {options['lr']}")
    if options["reset"] not in RESETS:
        raise ValueError(f"adaptation reset must be one of {RESETS}, got {options['reset']!r}")
    if options["optimizer_state"] not in OPTIMIZER_STATES:
        raise ValueError(
            f"adaptation optimizer_state must be one of {OPTIMIZER_STATES}, got {options['optimizer_state']!r}"
        )
    return options


@dataclass
class _AdaptedCopy:
    """One environment's adapted policy, self-supervised head and optimiser."""

    policy: DrQPolicy
    head: InverseDynamicsHead
    optimizer: th.optim.Optimizer


class PolicyAdapter:
    """A predictor (SB3's ``predict`` signature) that adapts a PAD model's shared layers during deployment.

    :param model: a trained :class:`~sb3_dsr.pad.pad.PAD` (any model with a self-supervised head).
    :param batch_size: augmented copies of the transition per update (PAD: 32).
    :param gradient_steps: updates per transition (PAD: 1).
    :param lr: learning rate of the adaptation; None keeps the self-supervised optimiser's (PAD: 1e-3).
    :param reset: "episode" (PAD: each episode starts from the trained weights) or "never" (it carries over).
    :param adapt_ss_head: False: only the shared convolutions change (PAD's paper); True: the SS branch and its MLP
        too (PAD's eval.py steps both optimisers).
    :param optimizer_state: "training" (PAD: Adam continues from the trained SS optimiser's state) or "fresh".
    """

    def __init__(
        self,
        model: SelfSupervisedModel,
        batch_size: int = 32,
        gradient_steps: int = 1,
        lr: float | None = None,
        reset: str = "episode",
        adapt_ss_head: bool = False,
        optimizer_state: str = "training",
    ) -> None:
        require_self_supervised_head(model)
        given = dict(batch_size=batch_size, gradient_steps=gradient_steps, lr=lr, reset=reset)
        given.update(adapt_ss_head=adapt_ss_head, optimizer_state=optimizer_state)
        options = check_adaptation_kwargs(given)
        self.model, self.lr, self.reset_mode = model, options["lr"], options["reset"]
        self.batch_size, self.gradient_steps = int(options["batch_size"]), int(options["gradient_steps"])
        self.adapt_ss_head, self.optimizer_state = bool(options["adapt_ss_head"]), options["optimizer_state"]
        self.n_envs: int | None = None
        self._copies: list[_AdaptedCopy | None] = []
        self._pending: list[tuple[th.Tensor, th.Tensor] | None] = []  # (o_t (1, C, H, W), scaled a_t (1, A))
        self._losses: list[th.Tensor] = []
        self.n_updates = 0

    # --- the adapted copies ---
    def _new_copy(self) -> _AdaptedCopy:
        model = self.model
        policy = copy.deepcopy(model.policy)
        head = copy.deepcopy(model.ss_head)
        policy.requires_grad_(False)  # only the shared layers (and, if asked, the head) are adapted
        for parameter in model.shared_parameters(policy.encoder):
            parameter.requires_grad_(True)
        head.requires_grad_(self.adapt_ss_head)
        optimizer = policy.optimizer_class(model.ss_param_groups(policy.encoder, head), **policy.optimizer_kwargs)
        if self.optimizer_state == "training":
            # A deep copy: load_state_dict keeps tensors that need no cast, and Adam updates its state in place.
            optimizer.load_state_dict(copy.deepcopy(model.ss_optimizer.state_dict()))
        if self.lr is not None:
            for group in optimizer.param_groups:
                group["lr"] = float(self.lr)
        return _AdaptedCopy(policy, head, optimizer)

    def reset(self, env_index: int | None = None) -> None:
        """Back to the trained weights: environment ``env_index``'s copy, or every copy."""
        indices = range(len(self._copies)) if env_index is None else [env_index]
        for index in indices:
            self._copies[index] = None
            self._pending[index] = None

    def adapted_policy(self, env_index: int = 0) -> DrQPolicy:
        """The policy environment ``env_index`` acts with now (the model's own until its first update)."""
        adapted = self._copies[env_index] if env_index < len(self._copies) else None
        return self.model.policy if adapted is None else adapted.policy

    def adapted_head(self, env_index: int = 0) -> InverseDynamicsHead:
        """The self-supervised head of environment ``env_index``'s copy (the model's until its first update)."""
        adapted = self._copies[env_index] if env_index < len(self._copies) else None
        return self.model.ss_head if adapted is None else adapted.head

    def update(self, env_index: int, observation: th.Tensor, action: th.Tensor, next_observation: th.Tensor) -> None:
        """``gradient_steps`` self-supervised updates of environment ``env_index``'s copy on ``batch_size``
        augmented copies of one transition: ``observation`` and ``next_observation`` (1, C, H, W) uint8 on the
        model's device, ``action`` (1, A) in the policy's [-1, 1] scale."""
        adapted = self._copies[env_index]
        if adapted is None:
            adapted = self._copies[env_index] = self._new_copy()
        adapted.policy.set_training_mode(True)
        adapted.head.train(True)
        actions = action.expand(self.batch_size, -1)
        with th.enable_grad():
            for _ in range(self.gradient_steps):
                loss = self.model.self_supervised_loss(
                    self.model.augment(observation, self.batch_size),
                    self.model.augment(next_observation, self.batch_size),
                    actions,
                    encoder=adapted.policy.encoder,
                    head=adapted.head,
                )
                step(loss, adapted.optimizer)
                self._losses.append(loss.detach())
                self.n_updates += 1
        adapted.policy.set_training_mode(False)
        adapted.head.train(False)

    def loss_history(self) -> np.ndarray:
        """The self-supervised loss of every update so far (before its step), in order."""
        if not self._losses:
            return np.zeros(0, dtype=np.float32)
        return th.stack(self._losses).float().cpu().numpy()

    # --- SB3's predictor interface ---
    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Adapt on the transition that ``observation`` completes, then act (SB3's ``predict`` signature).
        ``episode_start`` is required: it tells a new episode (no transition) from the next step of the current one.
        """
        if episode_start is None:
            raise ValueError(
                "PolicyAdapter.predict needs episode_start (True where an observation starts an episode), to "
                "know which observations continue a transition and when to reset: pass episode_start as SB3's "
                "evaluate_policy does, or use evaluate_with_adaptation."
            )
        policy = self.model.policy
        obs_tensor, vectorized = policy.obs_to_tensor(observation)
        n_envs = obs_tensor.shape[0]
        starts = np.asarray(episode_start, dtype=bool).reshape(-1)
        if starts.shape[0] != n_envs:
            raise ValueError(f"episode_start has {starts.shape[0]} entries for {n_envs} observations")
        if self.n_envs is None:
            self.n_envs = n_envs
            self._copies = [None] * n_envs
            self._pending = [None] * n_envs
        elif n_envs != self.n_envs:
            raise ValueError(
                f"PolicyAdapter was adapting {self.n_envs} environments and got {n_envs} observations: use one "
                "adapter per evaluation env"
            )
        observations = observation if vectorized else observation[None]
        actions = []
        for index in range(n_envs):
            next_obs = obs_tensor[index : index + 1]
            if starts[index]:
                self._pending[index] = None
                if self.reset_mode == "episode":
                    self._copies[index] = None
            elif self._pending[index] is not None:
                last_obs, last_action = self._pending[index]
                self.update(index, last_obs, last_action, next_obs)
            action, _ = self.adapted_policy(index).predict(observations[index], deterministic=deterministic)
            scaled = self.adapted_policy(index).scale_action(np.asarray(action, dtype=np.float32))
            self._pending[index] = (next_obs, th.as_tensor(scaled, device=next_obs.device).reshape(1, -1))
            actions.append(action)
        stacked = np.stack(actions)
        return (stacked if vectorized else stacked[0]), state


def evaluate_with_adaptation(
    model: SelfSupervisedModel,
    env: Any,
    n_eval_episodes: int = 10,
    deterministic: bool = True,
    render: bool = False,
    callback: Callable[[dict[str, Any], dict[str, Any]], None] | None = None,
    reward_threshold: float | None = None,
    return_episode_rewards: bool = False,
    warn: bool = True,
    adapt: bool = True,
    **adaptation_kwargs: Any,
) -> tuple[float, float] | tuple[list[float], list[int]]:
    """SB3's ``evaluate_policy`` (same arguments and return values) with policy adaptation during deployment: each
    env of ``env`` gets its own adapted copy. ``adapt=False`` is exactly ``evaluate_policy``; ``adaptation_kwargs``
    are options of :class:`PolicyAdapter`, over the model's ``adaptation_kwargs``.
    """
    predictor: Any = model
    if adapt:
        require_self_supervised_head(model)
        predictor = model.adapter(**adaptation_kwargs)
    return evaluate_policy(
        predictor, env, n_eval_episodes, deterministic, render, callback, reward_threshold, return_episode_rewards, warn
    )


class AdaptationEvalMixin:
    """Makes an ``EvalCallback`` (or a subclass) evaluate a PAD model with policy adaptation during deployment:
    ``class C(AdaptationEvalMixin, SomeEvalCallback)``. Each evaluation goes through a fresh :class:`PolicyAdapter`
    (``model.adapting``) and records ``eval/adaptation_updates`` and ``eval/adaptation_ss_loss``; training, the
    best-model file and the replay buffer see the unadapted model.

    :param adapt: False turns the adaptation off (the callback evaluates as its base class does).
    :param adaptation_kwargs: options of :class:`PolicyAdapter`, over the model's ``adaptation_kwargs``.
    """

    model: Any
    verbose: int
    logger: Any
    eval_freq: int
    n_calls: int

    def __init__(self, *args: Any, adapt: bool = True, adaptation_kwargs: dict[str, Any] | None = None, **kwargs: Any):
        super().__init__(*args, **kwargs)
        check_adaptation_kwargs(dict(adaptation_kwargs or {}))
        self.adapt = adapt
        self.adaptation_kwargs = dict(adaptation_kwargs or {})

    def _init_callback(self) -> None:
        super()._init_callback()  # type: ignore[misc]
        if self.adapt:
            require_self_supervised_head(self.model, "An evaluation with adaptation (adapt=True)")

    def _on_step(self) -> bool:
        # EvalCallback evaluates on these calls only; the other steps need no adapter.
        due = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        if not (self.adapt and due):
            return super()._on_step()  # type: ignore[misc]
        with self.model.adapting(**self.adaptation_kwargs) as adapter:
            continue_training = super()._on_step()  # type: ignore[misc]
        if adapter.n_updates:
            losses = adapter.loss_history()
            self.logger.record("eval/adaptation_updates", adapter.n_updates)
            self.logger.record("eval/adaptation_ss_loss", float(losses.mean()))
            if self.verbose >= 1:
                print(
                    f"Evaluated with policy adaptation during deployment (PAD): {adapter.n_updates} "
                    f"self-supervised updates of the shared layers, mean loss {losses.mean():.4f}"
                )
        return continue_training


class AdaptingEvalCallback(AdaptationEvalMixin, EvalCallback):
    """SB3's ``EvalCallback`` with policy adaptation during deployment (see :class:`AdaptationEvalMixin`)."""
