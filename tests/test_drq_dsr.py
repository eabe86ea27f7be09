"""DrQDSR: the gradient paths, targets and schedule of each preset through the real train() wiring, the critic's
batch distribution, save/load, and bad input."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer

import sb3_dsr.drq_dsr.drq_dsr as drq_dsr_module
from envs.toy import PixelPointMassEnv
from sb3_dsr import DrQDSR, DSRConfig
from sb3_dsr.drq_dsr import losses

th.set_num_threads(1)

SMALL = dict(buffer_size=2000, batch_size=16, learning_starts=40, policy_kwargs=dict(net_arch=[64, 64]))
ABLATIONS = {
    "paper": "paper",
    "reference": "reference",
    "reward_only": {"use_inverse": False, "use_forward": False},
    "inverse_only": {"use_reward": False, "use_forward": False},
    "forward_only": {"use_reward": False, "use_inverse": False},
    "one_step_forward": {"forward_objective": "one"},
    "both_kl_terms": {"forward_objective": "one_and_seq"},
    "online_target": {"forward_target": "online"},
    "buffer_action_pi_old": {"adaptive_pi_old": "buffer_action"},
    "separate_update": {"encoder_update": "separate"},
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
    assert ("forward_kl_seq" in logged) == (config.use_forward and config.forward_objective != "one")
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


def test_paper_kl_targets_come_from_the_target_encoder(monkeypatch):
    model = small_model("paper", seed=2)
    model.learn(50)
    target_outputs: list[th.Tensor] = []
    model.critic_target.encoder.register_forward_hook(lambda _m, _i, out: target_outputs.append(out))
    recorder = RecordingComputeLoss(monkeypatch)
    model.train(gradient_steps=1, batch_size=16)
    (q_inputs,) = [call["q_inputs"] for call in recorder.calls]
    T = model.dsr_config.seq_len
    assert set(q_inputs) == {T} and not q_inputs[T].requires_grad
    (target_pass,) = target_outputs  # the one target pass of the step: K copies of o_{t+1}, then o_{t+T}
    assert th.equal(q_inputs[T], target_pass[model.n_target_augs * 16 :])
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


@pytest.mark.parametrize("preset", ["paper", "reference"])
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


def test_reference_steps_the_encoder_twice_with_two_adam_states_after_the_critic_update():
    model = small_model("reference", seed=6)
    encoder_params = set(model.policy.encoder.parameters())
    dsr_params = {p for group in model.dsr_optimizer.param_groups for p in group["params"]}
    critic_params = {p for group in model.critic.optimizer.param_groups for p in group["params"]}
    assert encoder_params <= dsr_params and encoder_params <= critic_params
    model.learn(42)
    weight = model.policy.encoder.conv_layers[0].weight
    assert model.dsr_optimizer.state[weight]["step"] == model.critic.optimizer.state[weight]["step"] > 0
    assert not th.equal(model.dsr_optimizer.state[weight]["exp_avg"], model.critic.optimizer.state[weight]["exp_avg"])
    paper = small_model("paper", seed=6)
    assert not set(paper.policy.encoder.parameters()) & {
        p for group in paper.dsr_optimizer.param_groups for p in group["params"]
    }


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


def test_save_load_round_trips_heads_optimizer_old_actor_and_config(tmp_path):
    model = small_model("reference", seed=5)
    model.learn(70)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = DrQDSR.load(tmp_path / "model.zip", env=PixelPointMassEnv(size=24))
    assert loaded.dsr_config == model.dsr_config == DSRConfig.from_preset("reference")
    assert loaded._actor_updates == model._actor_updates > 0
    for name in ("dsr_heads", "old_actor", "policy"):
        a, b = getattr(model, name).state_dict(), getattr(loaded, name).state_dict()
        assert a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a), name
    state_a, state_b = model.dsr_optimizer.state_dict()["state"], loaded.dsr_optimizer.state_dict()["state"]
    assert state_a.keys() == state_b.keys() and all(
        th.equal(state_a[k]["exp_avg"], state_b[k]["exp_avg"]) for k in state_a
    )
    # Without its buffer a resumed model trains from the transitions it collects (short windows are masked).
    updates = loaded._n_updates
    loaded.learn(10, reset_num_timesteps=False)
    assert loaded._n_updates - updates == 10
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.size() == model.replay_buffer.size()


def test_bad_input_is_refused_with_the_fix():
    with pytest.raises(TypeError, match="windows"):
        small_model(replay_buffer_class=ReplayBuffer)
    with pytest.raises(ValueError, match="paper"):
        small_model("papr")
    with pytest.raises(ValueError, match="encoder_update='separate'"):
        small_model({"adaptive_timing": "after_actor_update"})


def test_non_finite_loss_names_the_term_and_step():
    class NanRewardEnv(PixelPointMassEnv):
        def step(self, action):
            obs, _, terminated, truncated, info = super().step(action)
            return obs, float("nan"), terminated, truncated, info

    model = small_model(env=NanRewardEnv(size=24))
    with pytest.raises(FloatingPointError, match=r"'(critic_loss|dsr_\w+)'.*step 0"):
        model.learn(60)
