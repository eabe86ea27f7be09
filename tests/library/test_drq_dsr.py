"""DrQDSR: the gradient paths, targets and schedule of each preset through the real train() wiring, the critic's
batch distribution, save/load, and bad input."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer

import sb3_dsr.drq_dsr.drq_dsr as drq_dsr_module
from sb3_dsr import DrQDSR, DSRConfig
from sb3_dsr.augmentations import random_shifts
from sb3_dsr.drq_dsr import losses
from tests.toy_env import PixelPointMassEnv

th.set_num_threads(1)

SMALL = dict(buffer_size=2000, batch_size=16, learning_starts=40, policy_kwargs=dict(net_arch=[64, 64]))
ABLATIONS = {
    "paper": "paper",
    "reference": "reference",
    "reward_only": {"use_inverse": False, "use_forward": False},
    "inverse_only": {"use_reward": False, "use_forward": False},
    "forward_only": {"use_reward": False, "use_inverse": False},
    "both_kl_terms": {"forward_objective": "one_and_seq"},
    "online_target": {"forward_target": "online"},
    "buffer_action_pi_old": {"adaptive_pi_old": "buffer_action"},
    "joint_update": {"encoder_update": "joint"},
}
TERM_KEYS = {
    "reward": ("reward", "reward_amp_err", "reward_phase_err"),
    "inverse": ("inverse", "inverse_amp_err", "inverse_phase_err"),
    "forward": ("forward_kl", "reconstruction", "delta"),
}


def small_model(dsr_kwargs=None, env=None, **kwargs) -> DrQDSR:
    return DrQDSR("CnnPolicy", env or PixelPointMassEnv(size=24), dsr_kwargs=dsr_kwargs, **{**SMALL, **kwargs})


class RecordingComputeLoss:
    """Wraps the real compute_loss to look, inside a real train() step, at what the algorithm passes it."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, probe=None) -> None:
        self.calls: list[dict] = []
        self.probe = probe  # called with each call's arguments while their graph is alive
        self.real = losses.compute_loss
        monkeypatch.setattr(drq_dsr_module, "compute_loss", self)

    def __call__(self, heads, config, z_window, actions, rewards, delta, q_inputs, mask, gamma):
        self.calls.append(
            dict(heads=heads, config=config, z_window=z_window, actions=actions, rewards=rewards, delta=delta,
                 q_inputs=q_inputs, mask=mask, gamma=gamma)
        )  # fmt: skip
        if self.probe is not None:
            self.calls[-1]["probe"] = self.probe(self.calls[-1])
        return self.real(heads, config, z_window, actions, rewards, delta, q_inputs, mask, gamma)


# The paper preset in `make test-fast`; the reference preset and every ablation in `make test`.
@pytest.mark.parametrize(
    "name", [name if name == "paper" else pytest.param(name, marks=pytest.mark.slow) for name in ABLATIONS]
)
def test_learns_with_each_preset_and_ablation_and_logs_its_terms(name):
    model = small_model(ABLATIONS[name], seed=0)
    model.learn(80)
    config = model.dsr_config
    logged = {k.removeprefix("train/dsr_") for k in model.logger.name_to_value if k.startswith("train/dsr_")}
    for term, enabled in (
        ("reward", config.use_reward),
        ("inverse", config.use_inverse),
        ("forward", config.use_forward),
    ):
        present = set(TERM_KEYS[term]) & logged
        assert present == (set(TERM_KEYS[term]) if enabled else set()), (term, logged)
    assert ("forward_kl_seq" in logged) == config.use_forward
    assert ("forward_kl_one" in logged) == (config.use_forward and config.forward_objective != "seq")
    assert {"total", "rho_median", "valid_windows"} <= logged
    assert model._n_updates == 80 - 40  # one gradient step per env step after learning_starts
    assert np.isfinite(model.logger.name_to_value["train/dsr_total"])


def _encoder_gradient(loss: th.Tensor, model: DrQDSR) -> float:
    grads = th.autograd.grad(loss, list(model.policy.encoder.parameters()), retain_graph=True, allow_unused=True)
    return sum(float(g.abs().sum()) for g in grads if g is not None)


@pytest.mark.parametrize(("preset", "reaches_encoder"), [("paper", False), ("reference", True)])
def test_reconstruction_trains_the_state_model_and_reaches_the_encoder_only_where_the_option_says(
    preset, reaches_encoder, monkeypatch
):
    model = small_model(preset, seed=1)
    model.learn(50)

    def gradients(call: dict) -> tuple[float, float, float]:
        config, z_window = call["config"], call["z_window"]
        rec_z = z_window[:, : config.seq_len] if config.reconstruction_latents == "window" else z_window[:, 0]
        rec = losses.reconstruction_loss(
            model.dsr_heads.state_model, rec_z, config.reconstruction, config.reconstruction_gradient, config.distance
        ).mean()
        state_grads = th.autograd.grad(rec, list(model.dsr_heads.state_model.parameters()), retain_graph=True)
        amp, phase = model.dsr_heads.inverse(z_window[:, : config.seq_len + 1])
        return (
            sum(float(g.abs().sum()) for g in state_grads),
            _encoder_gradient(rec, model),
            _encoder_gradient(amp.sum() + phase.sum(), model),
        )

    recorder = RecordingComputeLoss(monkeypatch, probe=gradients)
    model.train(gradient_steps=1, batch_size=16)
    for call in recorder.calls:
        to_state_model, to_encoder, inverse_to_encoder = call["probe"]
        assert to_state_model > 0
        assert (to_encoder > 0) == reaches_encoder
        assert inverse_to_encoder > 0  # the other terms do train the encoder through the same latents


@pytest.mark.parametrize("encoder_update", ["separate", "joint"])
def test_paper_kl_targets_come_from_the_target_encoder(encoder_update, monkeypatch):
    model = small_model({"encoder_update": encoder_update}, seed=2)
    model.learn(50)
    target_outputs: list[th.Tensor] = []
    model.critic_target.encoder.register_forward_hook(lambda _m, _i, out: target_outputs.append(out))
    recorder = RecordingComputeLoss(monkeypatch)
    model.train(gradient_steps=1, batch_size=16)
    (q_inputs,) = [call["q_inputs"] for call in recorder.calls]
    T = model.dsr_config.seq_len
    assert set(q_inputs) == {T} and not q_inputs[T].requires_grad
    if encoder_update == "joint":
        (target_pass,) = target_outputs  # the one target pass of the step: K copies of o_{t+1}, then o_{t+T}
        assert th.equal(q_inputs[T], target_pass[model.n_target_augs * 16 :])
    else:  # the critic's target pass (K copies of o_{t+1}), then the DSR step's (o_{t+T})
        assert [len(out) for out in target_outputs] == [model.n_target_augs * 16, 16]
        assert th.equal(q_inputs[T], target_outputs[1])
    assert not th.allclose(q_inputs[T], recorder.calls[0]["z_window"][:, T].detach())  # not the online latent


def test_reference_kl_targets_are_online_latents_with_gradient(monkeypatch):
    model = small_model("reference", seed=2)
    model.learn(50)

    def one_step_kl_gradient(call: dict) -> float:
        kls = losses.forward_kl(
            model.dsr_heads.transition, model.dsr_heads.state_model, call["z_window"][:, :4],
            call["actions"][:, :3], "one_and_seq", "reference", "mean",
        )  # fmt: skip
        # q's input z_{t+1} carries gradient: the KL's gradient on z_{t+1} is not zero.
        (grad,) = th.autograd.grad(kls[1].mean(), call["z_window"], retain_graph=True)
        return float(grad[:, 1].abs().sum())

    recorder = RecordingComputeLoss(monkeypatch, probe=one_step_kl_gradient)
    model.train(gradient_steps=1, batch_size=16)
    assert len(recorder.calls) == 2  # two minibatches per gradient step
    assert all(call["q_inputs"] == {} and call["probe"] > 0 for call in recorder.calls)


def test_delta_starts_off_then_follows_the_policy_change(monkeypatch):
    """Before the actor's first update there is no policy change: delta is 0; then it is eq. 16-17 per window,
    of the actor against its old copy, at the window starts the algorithm passes."""
    model = small_model("paper", seed=3)
    recorder = RecordingComputeLoss(monkeypatch)
    model.learn(41)  # exactly one gradient step; its actor update comes after delta is taken
    assert model._actor_updates == 1
    assert th.equal(recorder.calls[0]["delta"], th.zeros(16))
    model.learn(6, reset_num_timesteps=False)
    deltas = th.stack([call["delta"] for call in recorder.calls[1:]])  # (steps, B)
    assert (deltas > 0).all() and (deltas <= 1.2 + 1e-6).all()
    # At the current state: delta is the closed form of the actor against its old copy.
    z_start = recorder.calls[-1]["z_window"][:, 0].detach()
    delta, _ = model._adaptive_factor(z_start, recorder.calls[-1]["actions"][:, 0])
    with th.no_grad():
        change = (model.actor.mean_action(z_start) - model.old_actor.mean_action(z_start)).abs().clamp_min(1e-8)
    rho = (0.6 / change).mean(dim=1).numpy()
    np.testing.assert_allclose(delta.numpy(), np.minimum(rho, 1.2), rtol=1e-5)


def _terminating_env(seed: int):
    class HalfTerminating(PixelPointMassEnv):
        """Every other episode terminates at a random step; the others are truncated at 12 steps."""

        def __init__(self) -> None:
            super().__init__(size=16, episode_steps=12)
            self.episodes = 0
            self.rng = np.random.default_rng(seed)

        def reset(self, *, seed=None, options=None):
            self.episodes += 1
            self.end_at = int(self.rng.integers(3, 12)) if self.episodes % 2 else None
            return super().reset(seed=seed, options=options)

        def step(self, action):
            obs, reward, terminated, truncated, info = super().step(action)
            if self.end_at is not None and self._steps >= self.end_at:
                return obs, reward, True, False, info
            return obs, reward, terminated, truncated, info

    return HalfTerminating()


@pytest.mark.parametrize(
    "preset", ["paper", "reference", {"encoder_update": "joint"}], ids=["paper", "reference", "paper_joint"]
)
def test_terminal_transitions_reach_the_critic_as_often_as_sample_draws_them(preset, monkeypatch):
    model = DrQDSR(
        "CnnPolicy", _terminating_env(0), dsr_kwargs=preset, buffer_size=3000, batch_size=64,
        learning_starts=300, policy_kwargs=dict(net_arch=[32]), seed=4,
    )  # fmt: skip
    model.learn(301)  # fill the buffer with random episodes, one update
    dones: list[th.Tensor] = []
    real_target_q = model._target_q

    def recording_target_q(next_latent, next_target_latent, rewards, batch_dones, ent_coef):
        dones.append(batch_dones.clone())
        return real_target_q(next_latent, next_target_latent, rewards, batch_dones, ent_coef)

    monkeypatch.setattr(model, "_target_q", recording_target_q)
    model.train(gradient_steps=8, batch_size=64)
    critic_share = float(th.cat(dones).mean())
    n = sum(len(d) for d in dones)
    sample_share = float(np.mean([model.replay_buffer.sample(256).dones.mean().item() for _ in range(20)]))
    stored = model.replay_buffer
    exact = float((stored.dones[: stored.size()] * (1 - stored.timeouts[: stored.size()])).mean())
    assert 0.02 < exact < 0.2
    tolerance = 4 * np.sqrt(exact * (1 - exact) / n)  # 4 binomial standard errors
    assert abs(critic_share - exact) < tolerance, (critic_share, exact, tolerance)
    assert abs(sample_share - exact) < 4 * np.sqrt(exact * (1 - exact) / (20 * 256))


def test_reference_critic_target_reads_the_online_encoder(monkeypatch):
    for preset, online in (("reference", True), ("paper", False)):
        model = small_model(preset, seed=5)
        model.learn(50)
        seen: list[bool] = []
        real_target_q = model._target_q

        def recording(next_latent, next_target_latent, rewards, dones, ent_coef, seen=seen, real=real_target_q):
            seen.append(next_target_latent is next_latent)
            return real(next_latent, next_target_latent, rewards, dones, ent_coef)

        monkeypatch.setattr(model, "_target_q", recording)
        model.train(gradient_steps=1, batch_size=16)
        assert seen and all(flag == online for flag in seen), preset


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_separate_update_steps_the_encoder_with_two_adam_states(preset):
    """Both presets step the encoder twice per minibatch (Algorithm 1; the authors' two encoder optimizers): the
    critic optimizer owns encoder and Q heads, the DSR optimizer the DSR heads and the encoder, each with its own
    Adam state and the algorithm's lr and Adam's default betas; "joint" leaves the encoder to the critic's."""
    model = small_model(preset, seed=6)
    assert model.dsr_config.encoder_update == "separate"
    encoder_params = set(model.policy.encoder.parameters())
    dsr_params = {p for group in model.dsr_optimizer.param_groups for p in group["params"]}
    critic_params = {p for group in model.critic.optimizer.param_groups for p in group["params"]}
    assert dsr_params == encoder_params | set(model.dsr_heads.parameters())
    assert critic_params == set(model.critic.parameters()) >= encoder_params
    (group,) = model.dsr_optimizer.param_groups
    assert (group["lr"], group["betas"]) == (5e-4, (0.9, 0.999))
    model.learn(42)
    weight = model.policy.encoder.conv_layers[0].weight
    minibatches = model.dsr_config.minibatches_per_step
    assert model.dsr_optimizer.state[weight]["step"] == model.critic.optimizer.state[weight]["step"] == 2 * minibatches
    assert not th.equal(model.dsr_optimizer.state[weight]["exp_avg"], model.critic.optimizer.state[weight]["exp_avg"])
    joint = small_model({"preset": preset, "encoder_update": "joint", "adaptive_timing": "before_actor_update"})
    assert {p for group in joint.dsr_optimizer.param_groups for p in group["params"]} == set(
        joint.dsr_heads.parameters()
    )


def _adam(param: th.Tensor, grad: th.Tensor | None, state: dict, lr: float) -> th.Tensor:
    """torch.optim.Adam's update (betas 0.9, 0.999, eps 1e-8, no weight decay) in float64, from a state copy."""
    if grad is None:  # Adam skips a parameter without gradient
        return param.detach().double()
    step = float(state["step"]) + 1
    exp_avg = 0.9 * state["exp_avg"].double() + 0.1 * grad.double()
    exp_avg_sq = 0.999 * state["exp_avg_sq"].double() + 0.001 * grad.double().square()
    m_hat, v_hat = exp_avg / (1 - 0.9**step), exp_avg_sq / (1 - 0.999**step)
    return param.detach().double() - lr * m_hat / (v_hat.sqrt() + 1e-8)


def _hand_built_separate_step(snapshot: dict, windows, seed: int, dsr_on_updated_encoder: bool, aux_state: str):
    """Algorithm 1's two encoder steps written out by hand (augmentation_pad=0, so the shifted copies are the
    images): the critic's loss and Adam step on encoder and Q heads, then the DSR loss (eq. 8) on the window and
    an Adam step of DSR heads and encoder from the auxiliary optimizer's own state (``aux_state="dsr"``; "critic"
    reuses the critic's state, a wrong variant). Returns the new parameters by name (float64)."""
    policy, heads, old_actor = copy.deepcopy((snapshot["policy"], snapshot["heads"], snapshot["old_actor"]))
    cfg, lr, batch = snapshot["config"], snapshot["lr"], windows.observations.shape[0]
    encoder, rows, offsets = policy.critic.encoder, th.arange(batch), windows.offsets
    obs, next_obs = windows.observations[rows, offsets], windows.observations[rows, offsets + 1]
    actions, rewards = windows.actions[rows, offsets], windows.rewards[rows, offsets, None]
    dones = windows.dones[rows, offsets, None]
    th.manual_seed(seed)  # the step's random draws, in its order: shifts, the next action, shifts, the KL's samples
    copies = 2  # K = M = 2 (DrQ's); without shifts the copies are equal
    assert not random_shifts(2 * copies * batch, 0, th.device("cpu")).any()
    with th.no_grad():
        next_actions, next_log_prob = policy.actor.action_log_prob(encoder(next_obs).repeat(copies, 1))
        next_target = policy.critic_target.encoder(next_obs).repeat(copies, 1)
        target_q = th.cat(policy.critic_target.q_values(next_target, next_actions), dim=1)  # (K B, 2)
        next_v = target_q.min(dim=1, keepdim=True).values - snapshot["ent_coef"] * next_log_prob
        y = rewards + (1 - dones) * snapshot["gamma"] * next_v.view(copies, batch, 1).mean(dim=0)  # (B, 1)
    z = encoder(obs)
    critic_loss = sum(copies * (q - y).square().mean() for q in policy.critic.q_values(z, actions))
    critic_names, critic_params = zip(*policy.critic.named_parameters(), strict=True)
    grads = th.autograd.grad(critic_loss, critic_params)
    new = {
        f"critic.{name}": _adam(p, g, snapshot["critic_state"][name], lr)
        for name, p, g in zip(critic_names, critic_params, grads, strict=True)
    }
    if dsr_on_updated_encoder:
        with th.no_grad():
            for name, p in encoder.named_parameters():
                p.copy_(new[f"critic.encoder.{name}"])
    assert not random_shifts(cfg.n_latents * batch, 0, th.device("cpu")).any()
    z_window = encoder(windows.observations[:, : cfg.n_latents].flatten(0, 1)).view(batch, cfg.n_latents, -1)
    with th.no_grad():
        q_inputs = {cfg.seq_len: policy.critic_target.encoder(windows.observations[:, cfg.seq_len].contiguous())}
        z_start = z_window[:, 0]
        delta, _ = losses.adaptive_factor(policy.actor.mean_action(z_start), old_actor.mean_action(z_start))
    mask = None if bool(windows.valid.all()) else windows.valid
    dsr_loss, _ = losses.compute_loss(
        heads, cfg, z_window, windows.actions, windows.rewards, delta, q_inputs, mask, snapshot["gamma"]
    )
    named = [(f"encoder.{n}", p) for n, p in encoder.named_parameters()]
    named += [(f"heads.{n}", p) for n, p in heads.named_parameters()]
    grads = th.autograd.grad(dsr_loss, [p for _, p in named], allow_unused=True)
    states = dict(snapshot["dsr_state"])
    if aux_state == "critic":  # the wrong variant: one Adam state for both encoder steps
        states |= {f"encoder.{n}": snapshot["critic_state"][f"encoder.{n}"] for n, _ in encoder.named_parameters()}
    start = {f"encoder.{n}": new[f"critic.encoder.{n}"] for n, _ in encoder.named_parameters()}
    for (name, p), g in zip(named, grads, strict=True):
        new[name] = _adam(start.get(name, p), g, states[name], lr)
    return new


def test_separate_step_is_the_critic_adam_step_then_the_auxiliary_adam_step_of_algorithm_1(monkeypatch):
    lr, fp32 = 3e-3, dict(net_arch=[64, 64], encoder_kwargs=dict(precision="fp32"))
    kwargs = dict(seed=9, augmentation_pad=0, learning_rate=lr, policy_kwargs=fp32)
    model = small_model("paper", **kwargs)
    model.learn(61)  # 21 updates: both optimizers have an Adam history; the next step (22nd) is no actor step
    assert model._n_updates % 2 == 1 and model._actor_updates > 0
    twin = small_model("paper", **kwargs)  # the modules before the step, as a fresh copy
    for name in ("policy", "dsr_heads", "old_actor"):
        getattr(twin, name).load_state_dict(getattr(model, name).state_dict())
    critic_param = {p: name for name, p in model.critic.named_parameters()}
    dsr_param = {p: f"encoder.{n}" for n, p in model.policy.encoder.named_parameters()}
    dsr_param |= {p: f"heads.{n}" for n, p in model.dsr_heads.named_parameters()}
    snapshot = dict(
        policy=twin.policy, heads=twin.dsr_heads, old_actor=twin.old_actor, config=model.dsr_config, lr=lr,
        gamma=model.gamma, ent_coef=float(th.exp(model.log_ent_coef.detach())),
        critic_state={critic_param[p]: copy.deepcopy(s) for p, s in model.critic.optimizer.state.items()},
        dsr_state={dsr_param[p]: copy.deepcopy(s) for p, s in model.dsr_optimizer.state.items()},
    )  # fmt: skip
    sampled = []
    real_sample = model.replay_buffer.sample_transition_windows

    def recording_sample(*args, **kwargs):
        sampled.append(real_sample(*args, **kwargs))
        return sampled[-1]

    monkeypatch.setattr(model.replay_buffer, "sample_transition_windows", recording_sample)
    th.manual_seed(11)
    model.train(gradient_steps=1, batch_size=16)
    (windows,) = sampled
    after = {f"critic.{n}": p.detach().double() for n, p in model.critic.named_parameters()}
    after |= {f"encoder.{n}": p.detach().double() for n, p in model.policy.encoder.named_parameters()}
    after |= {f"heads.{n}": p.detach().double() for n, p in model.dsr_heads.named_parameters()}

    def distance_to(expected: dict) -> float:
        return max(float((after[k] - expected[k]).abs().max()) for k in expected if not k.startswith("critic.encoder"))

    hand = _hand_built_separate_step(snapshot, windows, 11, dsr_on_updated_encoder=True, aux_state="dsr")
    assert hand.keys() >= {k for k in after if not k.startswith("critic.encoder")}
    assert distance_to(hand) < 1e-6, distance_to(hand)
    # The check can fail: the auxiliary step on the encoder before the critic's update, or with the critic's
    # Adam state, moves the parameters differently by far more than the rounding allowed above.
    for on_updated, aux_state in ((False, "dsr"), (True, "critic")):
        wrong = _hand_built_separate_step(snapshot, windows, 11, dsr_on_updated_encoder=on_updated, aux_state=aux_state)
        assert distance_to(wrong) > 1e-4, (on_updated, aux_state, distance_to(wrong))


def test_reference_encoder_has_no_tanh_and_rewards_are_discounted_by_gamma(monkeypatch):
    model = small_model("reference", seed=7, gamma=0.9)
    assert model.policy.encoder.use_tanh is False and small_model("paper").policy.encoder.use_tanh is True
    obs = th.as_tensor(model.observation_space.sample()[None])
    with th.no_grad():
        h = model.policy.encoder.feature_map(obs).permute(0, 2, 3, 1).flatten(1)
        pre = model.policy.encoder.layer_norm(model.policy.encoder.projection(h.float()))
        th.testing.assert_close(model.policy.encoder(obs), pre, rtol=1e-2, atol=1e-2)
    model.learn(50)
    recorder = RecordingComputeLoss(monkeypatch)
    model.train(gradient_steps=1, batch_size=16)
    assert all(call["gamma"] == 0.9 for call in recorder.calls)
    with pytest.raises(ValueError, match="encoder_tanh"):
        small_model("reference", policy_kwargs=dict(net_arch=[64], encoder_kwargs=dict(use_tanh=True)))


def test_reference_updates_the_actor_twice_on_even_gradient_steps_and_not_on_odd_ones():
    """minibatches_per_step=2 runs two full updates under one gradient-step count (the authors' loop): the actor,
    due every 2 steps, is updated 2, 0, 2, 0 times by successive train(1) calls from an even step."""
    model = small_model("reference", seed=4)
    model.learn(50)
    counts = []
    for _ in range(4):
        even, before = model._n_updates % 2 == 0, model._actor_updates
        model.train(gradient_steps=1, batch_size=16)
        counts.append((even, model._actor_updates - before))
    assert sorted(counts) == [(False, 0), (False, 0), (True, 2), (True, 2)]


def test_reference_delta_is_taken_after_the_actor_update_on_fresh_shifts(monkeypatch):
    model = small_model("reference", seed=8, actor_update_interval=1)
    model.learn(50)
    snapshots: list[tuple[int, dict]] = []
    real = model._adaptive_factor

    def recording(z_start, buffer_actions):
        snapshots.append((model._actor_updates, copy.deepcopy(model.actor.state_dict())))
        return real(z_start, buffer_actions)

    monkeypatch.setattr(model, "_adaptive_factor", recording)
    updates = model._actor_updates
    model.train(gradient_steps=1, batch_size=16)
    # Two minibatches, each: actor update, then delta with the updated actor.
    assert [count for count, _ in snapshots] == [updates + 1, updates + 2]
    final = model.actor.state_dict()
    assert all(th.equal(snapshots[-1][1][k], final[k]) for k in final)


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_save_load_round_trips_heads_optimizers_old_actor_and_config_and_resume_continues_them(preset, tmp_path):
    model = small_model(preset, seed=5)
    model.learn(70)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = DrQDSR.load(tmp_path / "model.zip", env=PixelPointMassEnv(size=24))
    assert loaded.dsr_config == model.dsr_config == DSRConfig.from_preset(preset)
    assert loaded._actor_updates == model._actor_updates > 0
    for name in ("dsr_heads", "old_actor", "policy"):
        a, b = getattr(model, name).state_dict(), getattr(loaded, name).state_dict()
        assert a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a), name
    for label, saved, restored in (
        ("dsr", model.dsr_optimizer, loaded.dsr_optimizer),
        ("critic", model.critic.optimizer, loaded.critic.optimizer),
    ):
        state_a, state_b = saved.state_dict()["state"], restored.state_dict()["state"]
        assert state_a.keys() == state_b.keys() and all(
            th.equal(state_a[k][key], state_b[k][key]) for k in state_a for key in ("step", "exp_avg", "exp_avg_sq")
        ), label
    # The auxiliary optimizer holds the loaded encoder's parameters and continues its Adam state on resume.
    weight = loaded.policy.encoder.conv_layers[0].weight
    minibatches = loaded.dsr_config.minibatches_per_step
    steps_before = float(loaded.dsr_optimizer.state[weight]["step"])
    assert steps_before == (70 - 40) * minibatches
    # Without its buffer a resumed model trains from the transitions it collects (short windows are masked).
    updates = loaded._n_updates
    loaded.learn(10, reset_num_timesteps=False)
    assert loaded._n_updates - updates == 10
    for optimizer in (loaded.dsr_optimizer, loaded.critic.optimizer):
        assert float(optimizer.state[weight]["step"]) == steps_before + 10 * minibatches
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.size() == model.replay_buffer.size()


def test_bad_input_is_refused_with_the_fix():
    with pytest.raises(TypeError, match="windows"):
        small_model(replay_buffer_class=ReplayBuffer)
    with pytest.raises(ValueError, match="paper"):
        small_model("papr")
    with pytest.raises(ValueError, match="encoder_update='separate'"):
        small_model({"encoder_update": "joint", "adaptive_timing": "after_actor_update"})


def test_non_finite_loss_names_the_term_and_step():
    class NanRewardEnv(PixelPointMassEnv):
        def step(self, action):
            obs, _, terminated, truncated, info = super().step(action)
            return obs, float("nan"), terminated, truncated, info

    model = small_model(env=NanRewardEnv(size=24))
    with pytest.raises(FloatingPointError, match=r"'(critic_loss|dsr_\w+)'.*step 0"):
        model.learn(60)


@pytest.mark.extra("envs")  # reacher-easy: DistractingDMC
def test_a_window_longer_than_every_episode_is_refused_at_construction():
    """reacher-easy lasts 1000 physics steps = 250 agent steps at action repeat 4: seq_len=300 would leave every
    DSR term 0 (no window inside an episode), so it is refused, naming the episode length and the fix."""
    import gymnasium as gym
    from gymnasium.wrappers import TimeLimit

    import envs  # noqa: F401 - registers the IDs

    reacher = gym.make("DistractingDMC-reacher-easy-v0", size=48)
    with pytest.raises(ValueError) as error:
        small_model({"seq_len": 300}, env=reacher)
    message = str(error.value)
    assert "windows of 300" in message and "at most 250 agent steps" in message and "max_episode_steps" in message
    assert "seq_len and reward_seq_len <= 250" in message and "action_repeat" in message  # the fixes
    assert small_model({"seq_len": 250}, env=reacher).dsr_config.window_length == 250  # the longest that fits
    with pytest.raises(ValueError, match="at most 6 agent steps .the TimeLimit"):  # a TimeLimit counts too
        small_model({"seq_len": 3, "reward_seq_len": 8}, env=TimeLimit(PixelPointMassEnv(size=24), 6))
    reacher.close()


def test_a_run_without_any_window_inside_an_episode_warns_once_with_the_reason(monkeypatch):
    """Episodes that end early where the env cannot say so (a task's failure): after NO_WINDOW_UPDATES updates
    in a row without one window inside an episode, one warning says why the DSR loss is 0 and what to do."""

    class EndsEarly(PixelPointMassEnv):
        def step(self, action):
            obs, reward, terminated, truncated, info = super().step(action)
            return obs, reward, terminated or self._steps >= 3, truncated, info

    monkeypatch.setattr(drq_dsr_module, "NO_WINDOW_UPDATES", 5)
    model = small_model({"seq_len": 5}, env=EndsEarly(size=16), learning_starts=10, batch_size=4)
    with pytest.warns(UserWarning, match="inside one episode") as caught:
        model.learn(30)
    messages = [str(w.message) for w in caught if "DrQDSR: none of the last" in str(w.message)]
    assert len(messages) == 1  # once, though 20 updates had no window
    assert "the longest in the replay buffer has 3 transitions" in messages[0] and "at most 3" in messages[0]
    assert "plain DrQ" in messages[0]
