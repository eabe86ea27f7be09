"""DrQDSR: DrQ plus DSR's auxiliary encoder loss (eq. 8), trained inside ``train()``."""

from __future__ import annotations

import copy
import warnings
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import polyak_update

from sb3_dsr.augmentations import random_shifts, shifted_copies
from sb3_dsr.buffers import TransitionWindows
from sb3_dsr.common.checks import TrainStats
from sb3_dsr.common.persistence import episode_step_limit
from sb3_dsr.drq.drq import DrQ, step
from sb3_dsr.drq.policies import CnnPolicy, DrQActor, DrQPolicy
from sb3_dsr.drq_dsr.config import DSRConfig
from sb3_dsr.drq_dsr.heads import DSRHeads
from sb3_dsr.drq_dsr.losses import adaptive_factor, compute_loss

__all__ = ["NO_WINDOW_UPDATES", "DrQDSR"]

#: Consecutive updates without a single window inside one episode after which DrQDSR warns (once per model).
NO_WINDOW_UPDATES = 100


class DrQDSR(DrQ):
    """
    DrQ with DSR: intrinsic dynamics-driven scene representations (Liang, Lai and Liu).
    Paper: "Intrinsic Dynamics-Driven Generalizable Scene Representations for Vision-Oriented
    Decision-Making Applications", https://arxiv.org/abs/2405.19736

    Every minibatch samples transitions as SAC does (uniformly, terminal ones included), each inside a window of
    ``W = dsr_config.window_length`` consecutive transitions of its episode
    (:meth:`~sb3_dsr.buffers.SequenceReplayBuffer.sample_transition_windows`). The transitions are the critic's
    minibatch (DrQ's K/M augmented target and loss); the windows feed the DSR loss of eq. 8 (reward, eq. 13;
    inverse dynamics, eq. 11-12; the forward model, eq. 14-15, weighted by delta, eq. 16-17). A window never
    crosses an episode end; a transition of an episode shorter than W trains the critic only.

    ``encoder_update="separate"`` (both presets; Algorithm 1): the critic's update (``critic.optimizer``:
    encoder and Q heads), the actor's, then the DSR loss on freshly shifted encodings through the updated
    encoder, stepped by ``dsr_optimizer`` (heads and encoder, with Adam state of its own, as the authors' two
    optimizers). ``"joint"``: one batched encoder pass of the window and the critic's extra shifted copies, one
    backward of critic loss + DSR loss (``dsr_optimizer``: the heads only).

    :param policy: "CnnPolicy" (:class:`~sb3_dsr.drq.policies.DrQPolicy`).
    :param env: the environment (stacked uint8 frames, channel-first) or its Gymnasium ID.
    :param dsr_kwargs: None (the "paper" preset), a preset name ("paper" | "reference"), a
        :class:`~sb3_dsr.drq_dsr.config.DSRConfig`, or a dict of fields with an optional ``"preset"`` key.
    :param _init_setup_model: build the networks at construction.
    :param kwargs: DrQ's arguments (:class:`~sb3_dsr.drq.drq.DrQ`); ``learning_rate`` also sets the DSR
        optimizer's unless ``dsr_kwargs`` sets ``lr``, ``batch_size`` is the critic's and the DSR loss's, and
        ``replay_buffer_class`` must be a :class:`~sb3_dsr.buffers.SequenceReplayBuffer`.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"CnnPolicy": CnnPolicy, "DrQPolicy": DrQPolicy}
    dsr_heads: DSRHeads
    dsr_optimizer: th.optim.Optimizer
    old_actor: DrQActor

    def __init__(
        self,
        policy: str | type[DrQPolicy],
        env: GymEnv | str,
        *,
        dsr_kwargs: DSRConfig | dict[str, Any] | str | None = None,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(policy, env, **kwargs, _init_setup_model=False)
        self.dsr_config = DSRConfig.coerce(dsr_kwargs)
        self._apply_encoder_tanh()
        self._actor_updates = 0  # actor updates so far: before the first, the policy has not moved (eq. 17)
        if _init_setup_model:
            self._setup_model()

    def _apply_encoder_tanh(self) -> None:
        """Build the encoder with or without tanh as the DSR config asks (``encoder_tanh``)."""
        wanted = self.dsr_config.encoder_tanh
        if wanted is None:
            return
        encoder_kwargs = dict(self.policy_kwargs.get("encoder_kwargs") or {})
        given = encoder_kwargs.get("use_tanh")
        if given is not None and given != wanted:
            raise ValueError(
                f"DrQDSR: dsr_kwargs sets encoder_tanh={wanted} but policy_kwargs['encoder_kwargs'] sets "
                f"use_tanh={given}; remove one of them (encoder_tanh=None keeps the policy's setting)"
            )
        encoder_kwargs["use_tanh"] = wanted
        self.policy_kwargs = {**self.policy_kwargs, "encoder_kwargs": encoder_kwargs}

    def _check_window_fits_episodes(self) -> None:
        """Refuse windows longer than the env's episodes (where their length is known): none would lie inside one
        episode, every DSR term would be 0, and the run would be DrQ at DrQDSR's cost."""
        cfg = self.dsr_config
        known = episode_step_limit(self.env) if self.env is not None else None
        if known is None or cfg.window_length <= known[0]:
            return
        limit, source = known
        raise ValueError(
            f"DrQDSR: dsr_kwargs asks for windows of {cfg.window_length} consecutive transitions "
            f"(seq_len={cfg.seq_len}, reward_seq_len={cfg.reward_seq_len}), but an episode of this env lasts at most "
            f"{limit} agent steps ({source}): no window fits in an episode, so every DSR loss term would be 0 and the "
            f"run would be plain DrQ at DrQDSR's cost. Use seq_len and reward_seq_len <= {limit}, or longer episodes "
            "(a smaller action_repeat: a DistractingDMC episode is 1000 physics steps / action_repeat agent steps)."
        )

    def _note_windows(self, valid: th.Tensor, all_valid: bool) -> None:
        """Warn once when :data:`NO_WINDOW_UPDATES` updates in a row had no window inside one episode."""
        if all_valid or bool(valid.any()):
            self._updates_without_window = 0
            return
        self._updates_without_window = getattr(self, "_updates_without_window", 0) + 1
        if self._updates_without_window != NO_WINDOW_UPDATES or getattr(self, "_warned_no_window", False):
            return
        self._warned_no_window = True
        ids = self.replay_buffer.episode_ids[: self.replay_buffer.size()]
        longest = max(
            (int(np.unique(column, return_counts=True)[1].max()) for column in ids.T if len(column)), default=0
        )
        warnings.warn(
            f"DrQDSR: none of the last {NO_WINDOW_UPDATES} updates drew a window of "
            f"{self.dsr_config.window_length} transitions inside one episode (train/dsr_valid_windows 0), so every "
            "DSR loss term was 0 and the run trains as plain DrQ at DrQDSR's cost: the episodes are shorter than "
            f"the window (the longest in the replay buffer has {longest} transitions). Lower dsr_kwargs' seq_len "
            f"(and reward_seq_len) to at most {longest}, or make the episodes longer.",
            stacklevel=2,
        )

    def _setup_model(self) -> None:
        self._check_window_fits_episodes()
        super()._setup_model()
        if not hasattr(self.replay_buffer, "sample_transition_windows"):
            raise TypeError(
                f"DrQDSR samples windows of consecutive steps, which {type(self.replay_buffer).__name__} cannot do: "
                "leave replay_buffer_class unset (SequenceReplayBuffer) or pass a subclass of it."
            )
        action_dim = int(self.action_space.shape[0])
        self.dsr_heads = DSRHeads(self.dsr_config, self.policy.features_dim, action_dim).to(self.device)
        parameters = list(self.dsr_heads.parameters())
        lr = self.lr_schedule(self._current_progress_remaining) if self.dsr_config.lr is None else self.dsr_config.lr
        if self.dsr_config.encoder_update == "separate":
            # The auxiliary step's own Adam state for the encoder (the critic optimizer keeps its own): one Adam
            # over heads and encoder is two Adams of the same lr and betas, Adam being per parameter.
            parameters += list(self.policy.encoder.parameters())
        self.dsr_optimizer = self.policy.optimizer_class(parameters, lr=lr, **self.policy.optimizer_kwargs)
        # pi_old of eq. 17: an EMA of the actor, or the actor before its latest update (adaptive_pi_old).
        self.old_actor = copy.deepcopy(self.actor).requires_grad_(False)

    def _optimizers(self) -> list[th.optim.Optimizer]:
        optimizers = super()._optimizers()
        if self.dsr_config.lr is None:  # a fixed DSR lr is kept out of the schedule
            optimizers.append(self.dsr_optimizer)
        return optimizers

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        if self.replay_buffer.size() == 0:
            return
        stats = self._begin_train()
        self.dsr_heads.train(True)
        update = self._joint_update if self.dsr_config.encoder_update == "joint" else self._separate_update
        for _ in range(gradient_steps):
            # minibatches_per_step full updates per gradient step (Algorithm 1: 1; the "reference" preset: 2), all
            # under one _n_updates, as the authors' loop tests "step % actor_update_freq" for both minibatches of
            # a step: the actor and the target, due every 2 steps, are updated twice on even steps and not on odd
            # ones (0, 2, 0, 2 actor updates per train(1)), on average once per step as in DrQ.
            for _ in range(self.dsr_config.minibatches_per_step):
                # contiguous=False: overlapping views of each window's distinct frames, half the copying;
                # the update only reads them (shifts and casts make new tensors).
                windows = self.replay_buffer.sample_transition_windows(
                    batch_size, self.dsr_config.window_length, env=self._vec_normalize_env, contiguous=False
                )
                update(windows, stats)
            self._n_updates += 1
        self._record_stats(stats)

    # --- the two updates, "separate" (Algorithm 1's order) and "joint", and the stages they share ---
    def _separate_update(self, windows: TransitionWindows, stats: TrainStats) -> None:
        """Algorithm 1, lines 14-15: the critic's update, the actor's, then the DSR step (the class docstring)."""
        cfg, batch, pad = self.dsr_config, windows.offsets.shape[0], self.augmentation_pad
        rows, offsets = th.arange(batch, device=self.device), windows.offsets
        n_q, n_target = self.n_q_augs, self.n_target_augs
        ent_coef = self._current_ent_coef()

        # 1. The critic (DrQ's update): M shifted copies of o_t with gradient, K of o_{t+1} for the target; o_t
        #    is window position `offset`, o_{t+1} position `offset + 1`.
        sources = (rows.repeat(n_q + n_target), th.cat([offsets.repeat(n_q), (offsets + 1).repeat(n_target)]))
        critic_images = shifted_copies(windows.observations, sources, pad)  # ((M + K) B, C, H, W)
        latent = self.policy.encoder(critic_images[: n_q * batch])  # (M B, L)
        next_latent, next_target_latent = self._encode_next(
            critic_images[n_q * batch :], target_encoder=cfg.critic_target_encoder == "target"
        )
        critic_loss = self._window_critic_loss(windows, latent, next_latent, next_target_latent, ent_coef)
        step(critic_loss, self.critic.optimizer)
        stats.add(self._n_updates, critic_loss=critic_loss, ent_coef=ent_coef)

        # 2. The DSR latents: window positions 0 .. n_latents-1, freshly shifted, through the updated encoder;
        #    the target encoder reads the KL terms' positions with the same shifts (the same images).
        n = cfg.n_latents
        shifts = random_shifts(n * batch, pad, self.device).view(n, batch, 2)  # (position, window, 2)
        positions = [th.arange(n, device=self.device).repeat_interleave(batch)]  # position-major
        dsr_shifts = [shifts.flatten(0, 1)]
        for position in cfg.target_positions:
            positions.append(th.full_like(rows, position))
            dsr_shifts.append(shifts[position])
        sources = (rows.repeat(len(positions) - 1 + n), th.cat(positions))
        images = shifted_copies(windows.observations, sources, pad, th.cat(dsr_shifts))
        z_window = self.policy.encoder(images[: n * batch]).view(n, batch, -1).transpose(0, 1)  # (B, n, L)
        q_inputs = self._kl_targets(images[n * batch :], batch)

        # 3. delta (before or after the actor's update, adaptive_timing), the actor, the DSR step, the target.
        z_start = z_window[:, 0].detach()
        if cfg.adaptive_timing == "before_actor_update":
            delta, rho = self._adaptive_factor(z_start, windows.actions[:, 0])
        if self._is_due(self.actor_update_interval):
            self._actor_step(latent[:batch].detach(), ent_coef, stats)
        if cfg.adaptive_timing == "after_actor_update":
            delta, rho = self._adaptive_factor(z_start, windows.actions[:, 0])
        step(self._dsr_loss(windows, z_window, q_inputs, delta, rho, stats), self.dsr_optimizer)
        self._update_target_if_due()

    def _joint_update(self, windows: TransitionWindows, stats: TrainStats) -> None:
        """Critic loss and DSR loss through shared encoder passes and one backward; then the actor and the target."""
        cfg, batch, pad = self.dsr_config, windows.offsets.shape[0], self.augmentation_pad
        rows, offsets = th.arange(batch, device=self.device), windows.offsets
        n_q, n_target = self.n_q_augs, self.n_target_augs
        n_obs = windows.observations.shape[1]  # W + 1 window positions
        ent_coef = self._current_ent_coef()

        # 1. The images, one shifted copy each, in blocks of B rows (one row per window):
        #      blocks 0 .. W:            window positions 0 .. W                 (online, with gradient)
        #      the next M - 1 blocks:    more copies of o_t = position `offset`  (online, with gradient)
        #      the last K - 1 blocks:    more copies of o_{t+1} = `offset + 1`   (online, without gradient)
        #    The critic's first copy of o_t and of o_{t+1} are the window's own positions offset and offset + 1.
        #    The target encoder reads the K copies of o_{t+1} and the KL terms' positions: the same images.
        positions = th.arange(n_obs, device=self.device)
        sources = (
            th.cat([rows.repeat(n_obs), rows.repeat(n_q - 1), rows.repeat(n_target - 1)]),
            th.cat([positions.repeat_interleave(batch), offsets.repeat(n_q - 1), (offsets + 1).repeat(n_target - 1)]),
        )
        images = shifted_copies(windows.observations, sources, pad)  # (N, C, H, W), channels_last
        n_grad, n_rest = (n_obs + n_q - 1) * batch, (n_target - 1) * batch  # rows with gradient; the last ones
        target_rows = [(offsets + 1) * batch + rows, n_grad + th.arange(n_rest, device=self.device)]
        target_rows += [position * batch + rows for position in cfg.target_positions]
        pixels_last = images.permute(0, 2, 3, 1)  # the contiguous (N, H, W, C) storage: rows are whole images
        target_images = pixels_last.index_select(0, th.cat(target_rows)).permute(0, 3, 1, 2)

        # 2. The latents: the window's (with gradient), the critic's M copies of z_t, its K of z_{t+1}.
        online = self.policy.encoder(images[:n_grad])  # ((W + M) B, L)
        z_window = online[: n_obs * batch].view(n_obs, batch, -1).transpose(0, 1)  # (B, W+1, L)
        latent = th.cat([z_window[rows, offsets], online[n_obs * batch :]])  # (M B, L)
        with th.no_grad():
            next_rest = self.policy.encoder(images[n_grad : n_grad + n_rest])  # ((K-1) B, L)
            next_latent = th.cat([z_window[rows, offsets + 1].detach(), next_rest])  # (K B, L)
            target_latents = self.critic_target.encoder(target_images)
        next_target_latent = next_latent
        if cfg.critic_target_encoder == "target":
            next_target_latent = target_latents[: n_target * batch]  # (K B, L)
        q_inputs = self._kl_targets(target_latents[n_target * batch :], batch, encoded=True)

        # 3. Both losses, one backward (eq. 1 + eq. 8 into the encoder), then the actor and the target.
        critic_loss = self._window_critic_loss(windows, latent, next_latent, next_target_latent, ent_coef)
        delta, rho = self._adaptive_factor(z_window[:, 0].detach(), windows.actions[:, 0])
        dsr_loss = self._dsr_loss(windows, z_window, q_inputs, delta, rho, stats)
        step(critic_loss + dsr_loss, self.critic.optimizer, self.dsr_optimizer)
        stats.add(self._n_updates, critic_loss=critic_loss, ent_coef=ent_coef)
        if self._is_due(self.actor_update_interval):
            self._actor_step(latent[:batch].detach(), ent_coef, stats)
        self._update_target_if_due()

    def _window_critic_loss(
        self,
        windows: TransitionWindows,
        latent: th.Tensor,
        next_latent: th.Tensor,
        next_target_latent: th.Tensor,
        ent_coef: th.Tensor,
    ) -> th.Tensor:
        """DrQ's critic loss on the windows' transitions: the actions (B, A), rewards and dones (B, 1) are the
        windows' entries at their offsets."""
        rows, offsets = th.arange(windows.offsets.shape[0], device=self.device), windows.offsets
        actions = windows.actions[rows, offsets]
        rewards, dones = windows.rewards[rows, offsets, None], windows.dones[rows, offsets, None]
        target_q = self._target_q(next_latent, next_target_latent, rewards, dones, ent_coef)
        return self._critic_loss(latent, actions, target_q)

    def _kl_targets(self, images: th.Tensor, batch: int, encoded: bool = False) -> dict[int, th.Tensor]:
        """{window position: (B, L) target-encoder latent} of the KL terms' positions (``q_inputs`` of
        :func:`~sb3_dsr.drq_dsr.losses.compute_loss`), from their images (or ``encoded`` latents), in
        ``target_positions`` order; empty with ``forward_target="online"``."""
        positions = self.dsr_config.target_positions
        if not positions:
            return {}
        if not encoded:
            with th.no_grad():
                images = self.critic_target.encoder(images)
        return dict(zip(positions, images.split(batch), strict=True))

    def _adaptive_factor(self, z_start: th.Tensor, buffer_actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """delta (eq. 16) and rho (eq. 17), (B,) each, from the actor's mean action at the window starts z_t."""
        cfg = self.dsr_config
        with th.no_grad():
            pi_new = self.actor.mean_action(z_start)  # (B, A)
            if cfg.adaptive_pi_old == "buffer_action":
                pi_old = buffer_actions
            elif self._actor_updates == 0:
                # No update yet, so no measured policy change: the forward term starts switched off.
                zeros = z_start.new_zeros(z_start.shape[0])
                return zeros, zeros
            else:
                pi_old = self.old_actor.mean_action(z_start)
            return adaptive_factor(pi_new, pi_old, cfg.adaptive_c, cfg.adaptive_eps, cfg.adaptive_clip)

    def _actor_step(self, latent: th.Tensor, ent_coef: th.Tensor, stats: TrainStats) -> None:
        """DrQ's actor and temperature step, keeping eq. 17's pi_old: the actor before it (``"previous_actor"``)
        or its EMA (``"ema_actor"``)."""
        mode = self.dsr_config.adaptive_pi_old
        if mode == "previous_actor":
            self.old_actor.load_state_dict(self.actor.state_dict())
        self._actor_and_temperature_step(latent, ent_coef, stats)
        if mode == "ema_actor":
            polyak_update(self.actor.parameters(), self.old_actor.parameters(), self.dsr_config.adaptive_ema_tau)
        self._actor_updates += 1

    def _dsr_loss(
        self,
        windows: TransitionWindows,
        z_window: th.Tensor,
        q_inputs: dict[int, th.Tensor],
        delta: th.Tensor,
        rho: th.Tensor,
        stats: TrainStats,
    ) -> th.Tensor:
        """The DSR loss of eq. 8 on the windows that fit in their episode; its terms logged as ``dsr_*``."""
        mask = None if bool(windows.valid.all()) else windows.valid
        self._note_windows(windows.valid, all_valid=mask is None)
        loss, terms = compute_loss(
            self.dsr_heads,
            self.dsr_config,
            z_window,
            windows.actions,
            windows.rewards,
            delta,
            q_inputs,
            mask,
            self.gamma,
        )
        terms.update(rho_median=rho.float().median(), valid_windows=windows.valid.float().mean())
        stats.add(self._n_updates, **{f"dsr_{key}": value for key, value in terms.items()})
        return loss

    # --- persistence ---
    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "dsr_heads", "dsr_optimizer", "old_actor"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "dsr_heads", "dsr_optimizer", "old_actor"], variables
