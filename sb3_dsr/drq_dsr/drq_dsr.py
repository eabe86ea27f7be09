"""DrQDSR: DrQ plus DSR's auxiliary encoder loss (eq. 8), trained inside ``train()``."""

from __future__ import annotations

import copy
from collections import defaultdict
from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv

from sb3_dsr.buffers import WindowSamples
from sb3_dsr.drq.drq import DrQ, raise_if_not_finite
from sb3_dsr.drq.policies import CnnPolicy, DrQActor, DrQPolicy
from sb3_dsr.drq_dsr.config import DSRConfig
from sb3_dsr.drq_dsr.losses import DSRHeads, adaptive_factor, check_finite, compute_loss


class DrQDSR(DrQ):
    """
    DrQ with DSR: intrinsic dynamics-driven scene representations (Xu et al.).
    Paper: "Intrinsic Dynamics-Driven Generalizable Scene Representations for Vision-Oriented
    Decision-Making Applications", https://arxiv.org/abs/2405.19736

    Every gradient step samples windows o_t..o_{t+W} of one episode from the
    :class:`~sb3_dsr.buffers.SequenceReplayBuffer`; the window's first transition is the critic's minibatch
    (DrQ's K/M augmented target and loss), and the whole window feeds the DSR loss of eq. 8:
    DTFT-based reward prediction (eq. 13), DTFT-based inverse dynamics (eq. 11-12) and the latent-overshooting
    forward model (eq. 14-15) weighted by the adaptive factor delta (eq. 16-17). The encoder is trained by the
    sum of the critic loss and the DSR loss in one backward pass: the critic's encoding of o_t (first shift) is
    the DSR's z_t, and the first shifted copy of o_{t+1} is encoded once with gradient and serves both the DSR
    loss and, detached, the critic target's next action. All online encodings of a step are one batched call.

    :param policy: "CnnPolicy" (:class:`~sb3_dsr.drq.policies.DrQPolicy`).
    :param env: the environment or its Gymnasium ID (stacked uint8 frames, channel-first).
    :param dsr_kwargs: the DSR options: None (the "paper" preset), a preset name ("paper" | "reference"),
        a :class:`~sb3_dsr.drq_dsr.config.DSRConfig`, or a dict of fields with an optional ``"preset"`` key,
        e.g. ``{"preset": "reference", "use_forward": False}``. See the README's option table.
    :param kwargs: every other argument of :class:`~sb3_dsr.drq.drq.DrQ` (learning_rate, batch_size, ...).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"CnnPolicy": CnnPolicy, "DrQPolicy": DrQPolicy}
    dsr_heads: DSRHeads
    dsr_optimizer: th.optim.Optimizer
    previous_actor: DrQActor

    def __init__(
        self,
        policy: str | type[DrQPolicy],
        env: GymEnv | str,
        *,
        dsr_kwargs: DSRConfig | dict[str, Any] | str | None = None,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(policy, env, _init_setup_model=False, **kwargs)
        self.dsr_config = DSRConfig.coerce(dsr_kwargs)
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        if not hasattr(self.replay_buffer, "sample_windows"):
            raise TypeError(
                f"DrQDSR samples windows of consecutive steps, which {type(self.replay_buffer).__name__} cannot do: "
                "leave replay_buffer_class unset (SequenceReplayBuffer) or pass a subclass of it."
            )
        latent_dim = self.policy.features_dim
        action_dim = int(self.action_space.shape[0])
        self.dsr_heads = DSRHeads(self.dsr_config, latent_dim, action_dim).to(self.device)
        self.dsr_optimizer = self.policy.optimizer_class(
            self.dsr_heads.parameters(), lr=self._dsr_lr(), **self.policy.optimizer_kwargs
        )
        # The actor as it was before its latest update: pi_old of eq. 17 ("previous_actor").
        self.previous_actor = copy.deepcopy(self.actor).requires_grad_(False)

    def _dsr_lr(self) -> float:
        return (
            self.dsr_config.lr if self.dsr_config.lr is not None else self.lr_schedule(self._current_progress_remaining)
        )

    def _optimizers(self) -> list[th.optim.Optimizer]:
        optimizers = super()._optimizers()
        if self.dsr_config.lr is None:  # a fixed DSR lr is kept out of the schedule
            optimizers.append(self.dsr_optimizer)
        return optimizers

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        window = self.dsr_config.window_length
        if self.replay_buffer.size() <= 4 * window and self.replay_buffer.num_valid_windows(window) == 0:
            # A model resumed without its replay buffer: collect a few steps before the first update.
            self.logger.record("train/waiting_for_windows", 1)
            return
        self.policy.set_training_mode(True)
        self.dsr_heads.train(True)
        self._update_learning_rate(self._optimizers())
        stats: dict[str, list[float]] = defaultdict(list)
        for _ in range(gradient_steps):
            # The authors' code runs two full minibatch updates per agent step ("reference" preset).
            for _ in range(self.dsr_config.minibatches_per_step):
                # contiguous=False: overlapping views of each window's distinct frames, half the copying;
                # the step only reads them (shifts and casts make new tensors).
                windows = self.replay_buffer.sample_windows(
                    batch_size, self.dsr_config.window_length, env=self._vec_normalize_env, contiguous=False
                )
                self._drq_dsr_step(windows, stats)
            self._n_updates += 1
        self._record_stats(stats)

    def _adaptive_factor(self, latent: th.Tensor, buffer_actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """delta (eq. 16) and rho (eq. 17) from the actor's mean action on z_t (B, L) against pi_old."""
        cfg = self.dsr_config
        with th.no_grad():
            pi_new = self.actor.mean_action(latent)  # (B, A)
            if cfg.adaptive_pi_old == "buffer_action":
                pi_old = buffer_actions
            else:
                pi_old = self.previous_actor.mean_action(latent)
            delta = adaptive_factor(
                pi_new, pi_old, cfg.adaptive_c, cfg.adaptive_eps, cfg.adaptive_clip, cfg.adaptive_per_sample
            )
            rho = (cfg.adaptive_c / (pi_new - pi_old).abs().clamp_min(1e-8)).mean()
        return delta, rho

    def _drq_dsr_step(self, windows: WindowSamples, stats: dict[str, list[float]]) -> None:
        cfg = self.dsr_config
        n_q, n_target = self.n_q_augs, self.n_target_augs
        obs_seq = windows.observations  # (B, W+1, C, H, W) uint8
        batch = obs_seq.shape[0]
        n_latents = cfg.n_latents  # z_t .. z_{t+n-1} (n = max(T+1, Tr))
        ent_coef = self._current_ent_coef()

        # Shifted images: M copies of o_t (critic loss), K of o_{t+1} (critic target), one of each later o.
        obs_aug = self.augment(obs_seq[:, 0], n_q)  # (M*B, C, H, W)
        next_aug = self.augment(obs_seq[:, 1], n_target)  # (K*B, C, H, W)
        later_aug = self.augment(obs_seq[:, 2:n_latents].transpose(0, 1).flatten(0, 1), 1)  # ((n-2)*B, C, H, W)

        # One batched online pass with gradient: o_t (M copies), o_{t+1} (first copy), o_{t+2} .. o_{t+n-1}.
        online = self.policy.encoder(th.cat([obs_aug, next_aug[:batch], later_aug]))
        latent_obs, latent_next, latent_later = online.split([n_q * batch, batch, (n_latents - 2) * batch])
        z_window = th.stack([latent_obs[:batch], latent_next, *latent_later.split(batch)], dim=1)  # (B, n, L)

        # Without gradient: the other K-1 copies of o_{t+1} (online) and the target encoder's passes.
        wants_target_latent = cfg.use_forward and cfg.forward_target == "target_encoder"
        target_step = cfg.seq_len if cfg.forward_objective == "seq" else 1  # z_{t+T} or z_{t+1} (J^one)
        extra_target = wants_target_latent and target_step >= 2
        with th.no_grad():
            next_rest = self.policy.encoder(next_aug[batch:]) if n_target > 1 else latent_next[:0]
            next_latent = th.cat([latent_next.detach(), next_rest])  # (K*B, L)
            target_input = next_aug
            if extra_target:
                target_input = th.cat([next_aug, later_aug[(target_step - 2) * batch : (target_step - 1) * batch]])
            target_latents = self.critic_target.encoder(target_input)
            next_target_latent = target_latents[: n_target * batch]  # (K*B, L)
            z_last_target = None
            if wants_target_latent:
                z_last_target = target_latents[n_target * batch :] if extra_target else next_target_latent[:batch]

        actions, rewards, dones = windows.actions, windows.rewards, windows.dones  # (B, W, A), (B, W), (B, W)
        target_q = self._target_q(next_latent, next_target_latent, rewards[:, :1], dones[:, :1], ent_coef)
        critic_loss = self._critic_loss(latent_obs, actions[:, 0], target_q)
        delta, rho = self._adaptive_factor(latent_obs[:batch].detach(), actions[:, 0])
        dsr_loss, terms = compute_loss(self.dsr_heads, cfg, z_window, z_last_target, actions, rewards, delta)

        # One backward pass: the encoder gets the critic's and the DSR loss's gradients (eq. 8 + eq. 1).
        self.critic.optimizer.zero_grad(set_to_none=True)
        self.dsr_optimizer.zero_grad(set_to_none=True)
        (critic_loss + dsr_loss).backward()
        check_finite(
            {"critic_loss": critic_loss.detach(), **{f"dsr_{k}": v.detach() for k, v in terms.items()}}, self._n_updates
        )
        self.critic.optimizer.step()
        self.dsr_optimizer.step()

        stats["critic_loss"].append(critic_loss.item())
        stats["ent_coef"].append(ent_coef.item())
        stats["dsr_rho"].append(rho.item())
        for key, value in terms.items():
            stats[f"dsr_{key}"].append(float(value.detach().mean()))
        if self._is_actor_step():
            self.previous_actor.load_state_dict(self.actor.state_dict())
            self._actor_and_temperature_step(latent_obs[:batch].detach(), ent_coef, stats)
            raise_if_not_finite({"actor_loss": stats["actor_loss"][-1]}, self._n_updates, type(self).__name__)
        self._update_target_if_due()

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "dsr_heads", "dsr_optimizer", "previous_actor"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "dsr_heads", "dsr_optimizer", "previous_actor"], variables
