"""DrQ: SAC from pixels with random-shift augmentation of the critic's inputs and targets."""

from __future__ import annotations

import io
import pathlib
from collections.abc import Sequence
from typing import Any, ClassVar, TypeVar

import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import polyak_update

from sb3_dsr.augmentations import cropped_copies, shifted_copies
from sb3_dsr.buffers import SequenceReplayBuffer
from sb3_dsr.common.atomic import atomic_path
from sb3_dsr.common.checks import TrainStats
from sb3_dsr.common.persistence import (
    SAVED_BY_KEY,
    algorithm_name,
    check_replay_buffer,
    check_saved_algorithm,
    not_this_algorithm_error,
)
from sb3_dsr.drq.policies import CnnPolicy, DrQPolicy, check_image_observation_space

SelfDrQ = TypeVar("SelfDrQ", bound="DrQ")


def step(loss: th.Tensor, *optimizers: th.optim.Optimizer) -> None:
    """One optimisation step of ``loss``: every optimizer's gradients cleared, one backward, each one stepped."""
    for optimizer in optimizers:
        optimizer.zero_grad(set_to_none=True)
    loss.backward()
    for optimizer in optimizers:
        optimizer.step()


def q_regression_loss(q_values: Sequence[th.Tensor], target_q: th.Tensor) -> th.Tensor:
    """DrQ's critic regression ``sum_heads sum_copies mean_b (Q - target)^2`` (a sum, not an average, over the
    copies, as in DrQ's paper and code) of one (M*B, 1) tensor per Q head, copy-major, against (B, 1) targets."""
    loss = target_q.new_zeros(())
    for q in q_values:
        squared_error = (q.view(-1, target_q.shape[0]) - target_q.view(1, -1)).square()  # (M, B)
        loss = loss + squared_error.mean(dim=1).sum()
    return loss


#: SAC's arguments that work here at SAC's default only (the value in :data:`SAC_DEFAULTS`), each with why another
#: value cannot and what to pass; the refusal names the value given.
SAC_DEFAULTS = dict(optimize_memory_usage=False, n_steps=1, use_sde=False, sde_sample_freq=-1, use_sde_at_warmup=False)
SAC_ONLY_ARGUMENTS: dict[str, str] = {
    "optimize_memory_usage": "is unnecessary: the default SequenceReplayBuffer already stores each frame once (SB3's "
    "optimize_memory_usage=True still keeps a full stack). Leave optimize_memory_usage=False.",
    "n_steps": "is not supported: the critic target is DrQ's one-step soft Bellman target (averaged over "
    "n_target_augs shifts), n-step returns are not implemented. Pass n_steps=1 (the default).",
    "use_sde": "is not supported: there is no gSDE here, the network outputs the actor's log-std (log_std_bounds). "
    "Pass use_sde=False; for more exploration noise pass action_noise (NormalActionNoise).",
    "sde_sample_freq": "is a gSDE option and gSDE is not supported. Remove it (leave sde_sample_freq=-1).",
    "use_sde_at_warmup": "is a gSDE option and gSDE is not supported (the warm-up steps take uniform random "
    "actions). Remove it (leave use_sde_at_warmup=False).",
}


def refuse_sac_only_arguments(algorithm: type, replay_buffer_class: type[ReplayBuffer] | None, **given: Any) -> None:
    """Refuse the :data:`SAC_ONLY_ARGUMENTS` ``given`` at another value than SAC's default, naming each and what
    to pass instead; at the defaults they are accepted, so code and rl-zoo3 configurations for SAC keep working."""
    if replay_buffer_class is not None and not issubclass(replay_buffer_class, SequenceReplayBuffer):
        given["optimize_memory_usage"] = False  # SB3's own buffers implement it
    refusals = [
        f"{name}={given[name]} {why}" for name, why in SAC_ONLY_ARGUMENTS.items() if given[name] != SAC_DEFAULTS[name]
    ]
    if refusals:
        raise ValueError(f"{algorithm.__name__}: " + " ".join(refusals))


class DrQ(SAC):
    """
    DrQ: Data-regularized Q (Kostrikov et al., 2021), SAC from pixels with image augmentation.
    Paper: https://arxiv.org/abs/2004.13649 ; it is the "DrQ" baseline of DSR (https://arxiv.org/abs/2405.19736).

    Differences from SB3's SAC: the critic owns the pixel encoder and trains it, the actor reads the encoder's
    latent with gradients stopped, the target critic keeps an EMA copy of encoder and Q heads, the critic's target
    is averaged over ``n_target_augs`` (K) random shifts of the next observation and its loss over ``n_q_augs`` (M)
    shifts of the observation, and the actor and the target are updated every 2 gradient steps (Table A1 of DSR).

    :param policy: "CnnPolicy" (:class:`~sb3_dsr.drq.policies.DrQPolicy`) or a subclass.
    :param env: the environment (stacked uint8 frames, channel-first) or its Gymnasium ID.
    :param learning_rate: Adam learning rate of actor, critic (with encoder) and temperature (Table A1: 5e-4).
    :param buffer_size: replay capacity in transitions (Table A1: 100,000).
    :param learning_starts: random-action steps before learning (DrQ: 1000).
    :param batch_size: minibatch size (Table A1: 256).
    :param tau: EMA rate of the target critic, encoder included (DrQ: 0.01).
    :param replay_buffer_class: defaults to :class:`~sb3_dsr.buffers.SequenceReplayBuffer` (each frame stored once).
    :param ent_coef: entropy coefficient; "auto_0.1" learns it from the initial temperature 0.1 (Table A1).
    :param target_update_interval: gradient steps between target updates (DrQ: 2).
    :param actor_update_interval: gradient steps between actor and temperature updates (DrQ: 2).
    :param n_target_augs: K, augmented copies of the next observation averaged in the critic target.
    :param n_q_augs: M, augmented copies of the observation in the critic loss.
    :param augmentation_pad: random-shift padding in pixels (0 disables the augmentation).
    :param ent_coef_betas: Adam betas of the temperature optimiser (beta1 = 0.5, the DSR authors'; DrQ, SAC: 0.9).
    :param optimize_memory_usage: True is refused with the default buffer (it stores each frame once).
    :param n_steps: SAC's n-step returns, accepted at 1 only.
    :param use_sde: accepted at False only (no gSDE here); likewise ``sde_sample_freq=-1``, ``use_sde_at_warmup=False``.
    :param policy_kwargs: :class:`~sb3_dsr.drq.policies.DrQPolicy`'s arguments.

    The other arguments are SAC's (``gamma``, ``train_freq``, ``gradient_steps``, ``action_noise``,
    ``replay_buffer_kwargs``, ``target_entropy``, ``stats_window_size``, ``tensorboard_log``, ``verbose``,
    ``seed``, ``device``, ``_init_setup_model``).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"CnnPolicy": CnnPolicy, "DrQPolicy": DrQPolicy}
    policy: DrQPolicy
    #: What the baselines (:class:`~sb3_dsr.common.baseline.BaselineDrQ`) set per model; DrQ's settings here:
    #: the random shift, and one EMA rate (``tau``) for the whole target critic.
    augmentation: str = "shift"
    crop_size: tuple[int, int] = (84, 84)
    encoder_tau: float | None = None

    def __init__(
        self,
        policy: str | type[DrQPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 5e-4,
        buffer_size: int = 100_000,
        learning_starts: int = 1000,
        batch_size: int = 256,
        tau: float = 0.01,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        ent_coef: str | float = "auto_0.1",
        target_update_interval: int = 2,
        actor_update_interval: int = 2,
        target_entropy: str | float = "auto",
        n_target_augs: int = 2,
        n_q_augs: int = 2,
        augmentation_pad: int = 4,
        ent_coef_betas: tuple[float, float] = (0.5, 0.999),
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        given = dict(optimize_memory_usage=optimize_memory_usage, n_steps=n_steps, use_sde=use_sde)
        given.update(sde_sample_freq=sde_sample_freq, use_sde_at_warmup=use_sde_at_warmup)
        refuse_sac_only_arguments(type(self), replay_buffer_class, **given)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class or SequenceReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            target_entropy=target_entropy,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if n_target_augs < 1 or n_q_augs < 1:
            raise ValueError(f"n_target_augs and n_q_augs must be >= 1, got K={n_target_augs}, M={n_q_augs}")
        if actor_update_interval < 1 or target_update_interval < 1:
            raise ValueError("actor_update_interval and target_update_interval must be >= 1")
        self.actor_update_interval, self.augmentation_pad = actor_update_interval, augmentation_pad
        self.n_target_augs, self.n_q_augs = n_target_augs, n_q_augs
        self.ent_coef_betas = tuple(ent_coef_betas)
        if _init_setup_model:
            self._setup_model()

    def _get_policy_from_name(self, policy_name: str) -> type[BasePolicy]:
        if policy_name not in self.policy_aliases:
            raise ValueError(
                f"{type(self).__name__} has no policy {policy_name!r}: it learns from pixels with 'CnnPolicy' "
                f"(choices: {sorted(self.policy_aliases)}). SAC's 'MlpPolicy' and 'MultiInputPolicy' (vector and "
                "dict observations) have no counterpart here."
            )
        return super()._get_policy_from_name(policy_name)

    def _setup_model(self) -> None:
        check_image_observation_space(self.observation_space, type(self).__name__)
        super()._setup_model()
        if self.ent_coef_optimizer is not None:
            self.ent_coef_optimizer = th.optim.Adam(
                [self.log_ent_coef], lr=self.lr_schedule(1), betas=self.ent_coef_betas
            )

    # --- the update (DrQ-v2's update_critic / update_actor / update) ---
    # train() samples a minibatch and calls _update(), one gradient step that reads top to bottom. Each algorithm
    # writes its own _update (CURL, PAD, SVEA, DrQDSR) from the pieces below, which all share and none overrides.

    def augment(self, observations: th.Tensor, n_copies: int) -> th.Tensor:
        """(B, C, H, W) -> (n_copies * B, C, h, w), copy-major, channels_last: ``n_copies`` independent random
        shifts of each image (with a baseline's ``augmentation="crop"``: random ``crop_size`` windows)."""
        if self.augmentation == "crop":
            return cropped_copies(observations, self.crop_size, n_copies)
        if self.augmentation_pad == 0 and n_copies == 1:
            return observations
        source = th.arange(observations.shape[0], device=observations.device).repeat(n_copies)
        return shifted_copies(observations, (source,), self.augmentation_pad)

    def _current_ent_coef(self) -> th.Tensor:
        if self.log_ent_coef is not None:
            return th.exp(self.log_ent_coef.detach())
        return self.ent_coef_tensor

    def _is_due(self, interval: int) -> bool:
        """Whether this gradient step (``_n_updates``, counted from 0) is one of every ``interval``."""
        return self._n_updates % interval == 0

    def _encode_next(self, next_obs_aug: th.Tensor, target_encoder: bool = True) -> tuple[th.Tensor, th.Tensor]:
        """Without gradient, the (K*B, L) latents of the K augmented next observations: the online encoder's (they
        draw the next actions) and the target encoder's (the target Q heads read them; ``target_encoder=False``
        reads the online latents there too, the DSR authors' code)."""
        with th.no_grad():
            next_latent = self.policy.encoder(next_obs_aug)
            return next_latent, self.critic_target.encoder(next_obs_aug) if target_encoder else next_latent

    def _target_q(
        self,
        next_latent: th.Tensor,
        next_target_latent: th.Tensor,
        rewards: th.Tensor,
        dones: th.Tensor,
        ent_coef: th.Tensor,
    ) -> th.Tensor:
        """Soft Bellman target (B, 1), without gradient, averaged over the K augmentations (DrQ eq. 3): the next
        actions from ``next_latent`` (K*B, L), the target Q heads on ``next_target_latent`` of the same images."""
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(next_latent)  # (K*B, A), (K*B, 1)
            target_q = th.cat(self.critic_target.q_values(next_target_latent, next_actions), dim=1)  # (K*B, n_q)
            next_v = target_q.min(dim=1, keepdim=True).values - ent_coef * next_log_prob  # (K*B, 1)
            next_v = next_v.view(-1, rewards.shape[0], 1).mean(dim=0)  # (B, 1)
            return rewards + (1.0 - dones) * self.gamma * next_v

    def _critic_loss(self, latent: th.Tensor, actions: th.Tensor, target_q: th.Tensor) -> th.Tensor:
        """DrQ's critic loss: :func:`q_regression_loss` of the Q heads on (M*B, L) latents, (B, A) actions."""
        n_copies = latent.shape[0] // actions.shape[0]
        return q_regression_loss(self.critic.q_values(latent, actions.repeat(n_copies, 1)), target_q)

    def _actor_and_temperature_step(self, latent: th.Tensor, ent_coef: th.Tensor, stats: TrainStats) -> None:
        """SAC's actor loss on a detached latent (B, L), then the temperature loss."""
        actions_pi, log_prob = self.actor.action_log_prob(latent)
        q_pi = th.cat(self.critic.q_values(latent, actions_pi), dim=1).min(dim=1, keepdim=True).values
        actor_loss = (ent_coef * log_prob - q_pi).mean()
        step(actor_loss, self.actor.optimizer)
        stats.add(self._n_updates, actor_loss=actor_loss, entropy=-log_prob.detach().mean())
        if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
            ent_coef_loss = -(self.log_ent_coef * (log_prob.detach() + self.target_entropy)).mean()
            step(ent_coef_loss, self.ent_coef_optimizer)
            stats.add(self._n_updates, ent_coef_loss=ent_coef_loss)

    def _update_target_if_due(self) -> None:
        """Every ``target_update_interval`` steps, the target critic's EMA at ``tau`` (the encoder at ``encoder_tau``
        when set: CURL's and PAD's two rates); BatchNorm statistics are copied, as SAC does (SB3 issue #996)."""
        if not self._is_due(self.target_update_interval):
            return
        if self.encoder_tau is None:
            polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
        else:
            polyak_update(self.critic.q_networks.parameters(), self.critic_target.q_networks.parameters(), self.tau)
            polyak_update(self.critic.encoder.parameters(), self.critic_target.encoder.parameters(), self.encoder_tau)
        polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

    def _optimizers(self) -> list[th.optim.Optimizer]:
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        return optimizers

    def _begin_train(self) -> TrainStats:
        """What every ``train()`` call starts with: training mode, learning rates, the loss bookkeeping."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self._optimizers())
        return TrainStats(type(self).__name__)

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        stats = self._begin_train()
        for _ in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            self._update(data, stats)
            self._n_updates += 1
        self._record_stats(stats)

    def _update(self, data: ReplayBufferSamples, stats: TrainStats) -> None:
        """One DrQ gradient step: M augmented copies of o_t for the critic loss, K of o_{t+1} for its target."""
        obs_aug = self.augment(data.observations, self.n_q_augs)  # (M*B, C, H, W)
        next_obs_aug = self.augment(data.next_observations, self.n_target_augs)  # (K*B, C, H, W)
        self._sac_update(obs_aug, next_obs_aug, data, stats)

    def _sac_update(
        self, obs_aug: th.Tensor, next_obs_aug: th.Tensor, data: ReplayBufferSamples, stats: TrainStats
    ) -> None:
        """DrQ's gradient step on M (K) copy-major augmented copies of the (next) observations: the critic's
        update, the actor's and the target's when due. CURL and PAD call it, then their auxiliary update."""
        actions, batch = data.actions, data.actions.shape[0]
        ent_coef = self._current_ent_coef()
        latent = self.policy.encoder(obs_aug)  # (M*B, L), trains the encoder
        next_latent, next_target_latent = self._encode_next(next_obs_aug)  # (K*B, L) each
        target_q = self._target_q(next_latent, next_target_latent, data.rewards, data.dones, ent_coef)
        critic_loss = self._critic_loss(latent, actions, target_q)
        step(critic_loss, self.critic.optimizer)
        stats.add(self._n_updates, critic_loss=critic_loss, ent_coef=ent_coef)
        if self._is_due(self.actor_update_interval):
            self._actor_and_temperature_step(latent[:batch].detach(), ent_coef, stats)
        self._update_target_if_due()

    def _record_stats(self, stats: TrainStats) -> None:
        """One transfer for all terms of the call; raises on a non-finite term (naming it and its step)."""
        means = stats.finalize()
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key, value in means.items():
            self.logger.record(f"train/{key}", value)

    def learn(
        self: SelfDrQ,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDrQ:
        """SAC's ``learn``; TensorBoard runs are named after the class ("DrQ", "DrQDSR") unless ``tb_log_name``."""
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name or type(self).__name__,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    # --- persistence: everything round-trips, and files are replaced atomically ---
    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: list[str] | None = None,
        include: list[str] | None = None,
    ) -> None:
        setattr(self, SAVED_BY_KEY, algorithm_name(type(self)))  # saved in the zip's data: load names it
        if not isinstance(path, (str, pathlib.Path)):
            super().save(path, exclude=exclude, include=include)
            return
        with atomic_path(path, ".zip") as tmp:
            super().save(tmp, exclude=exclude, include=include)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfDrQ],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfDrQ:
        """SB3's ``load``; a zip that another algorithm saved is refused, naming it and the ``load`` to use."""
        check_saved_algorithm(cls, path)
        try:
            return super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        except KeyError as error:  # an older zip that does not name its algorithm, holding another one's state
            raise not_this_algorithm_error(cls, path, error) from error

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        """SB3's ``load_replay_buffer``; a buffer of another env count or shape is refused (the model's buffer is
        kept), naming the buffer and the fix."""
        own = getattr(self, "replay_buffer", None)
        super().load_replay_buffer(path, truncate_last_traj)
        try:
            check_replay_buffer(self, self.replay_buffer, path)
        except ValueError:
            if own is None:
                del self.replay_buffer
            else:
                self.replay_buffer = own
            raise

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        if not isinstance(path, (str, pathlib.Path)):
            super().save_replay_buffer(path)
            return
        with atomic_path(path, ".pkl") as tmp:
            super().save_replay_buffer(tmp)
