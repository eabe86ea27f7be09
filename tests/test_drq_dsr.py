"""DrQDSR: every preset and ablation trains, the DSR terms reach the encoder through the algorithm's wiring,
everything round-trips through save/load, and bad input fails loudly."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer

import sb3_dsr.drq_dsr.drq_dsr as drq_dsr_module
from envs.toy import PixelPointMassEnv
from sb3_dsr import DrQDSR, DSRConfig

th.set_num_threads(1)

SMALL = dict(buffer_size=2000, batch_size=16, learning_starts=40, policy_kwargs=dict(net_arch=[64, 64]))
ABLATIONS = {
    "paper": "paper",
    "reference": "reference",
    "reward_only": {"use_inverse": False, "use_forward": False},
    "inverse_only": {"use_reward": False, "use_forward": False},
    "forward_only": {"use_reward": False, "use_inverse": False},
    "one_step_forward": {"forward_objective": "one"},
    "online_target": {"forward_target": "online"},
    "buffer_action_pi_old": {"adaptive_pi_old": "buffer_action"},
}
TERM_KEYS = {
    "reward": ("reward", "reward_amp_err", "reward_phase_err"),
    "inverse": ("inverse", "inverse_amp_err", "inverse_phase_err"),
    "forward": ("forward_kl_one", "forward_kl", "reconstruction", "delta"),
}


def small_model(dsr_kwargs=None, env=None, **kwargs) -> DrQDSR:
    return DrQDSR("CnnPolicy", env or PixelPointMassEnv(size=24), dsr_kwargs=dsr_kwargs, **{**SMALL, **kwargs})


@pytest.mark.parametrize("name", list(ABLATIONS))
def test_learns_with_each_preset_and_ablation(name):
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
    assert ("forward_kl_seq" in logged) == (config.use_forward and config.forward_objective == "seq")
    assert {"total", "rho"} <= logged
    assert model._n_updates == 80 - 40  # one gradient step per env step after learning_starts
    assert np.isfinite(model.logger.name_to_value["train/dsr_total"])


def test_each_term_sends_gradient_to_the_encoder_through_the_algorithm(monkeypatch):
    """Wrap the real compute_loss to take, inside a real train() step, each term's gradient on the encoder."""
    model = small_model(seed=1)
    model.learn(60)
    encoder_params = list(model.policy.encoder.parameters())
    seen: dict[str, float] = {}
    real_compute_loss = drq_dsr_module.compute_loss

    def recording_compute_loss(heads, config, z_window, z_last_target, actions, rewards, delta):
        total, terms = real_compute_loss(heads, config, z_window, z_last_target, actions, rewards, delta)
        for key in ("reward", "inverse", "forward_kl", "reconstruction"):
            grads = th.autograd.grad(terms[key], encoder_params, retain_graph=True, allow_unused=True)
            seen[key] = sum(float(g.abs().sum()) for g in grads if g is not None)
        assert z_last_target is not None and not z_last_target.requires_grad  # paper: target encoder, no gradient
        return total, terms

    monkeypatch.setattr(drq_dsr_module, "compute_loss", recording_compute_loss)
    model.train(gradient_steps=1, batch_size=16)
    assert set(seen) == {"reward", "inverse", "forward_kl", "reconstruction"}
    assert all(value > 0 for value in seen.values()), seen


def test_switched_off_terms_build_no_heads_and_leave_the_encoder_to_the_critic():
    model = small_model({"use_reward": False, "use_inverse": False, "use_forward": True}, seed=2)
    assert model.dsr_heads.reward is None and model.dsr_heads.inverse is None
    with pytest.raises(ValueError, match="at least one"):
        small_model({"use_reward": False, "use_inverse": False, "use_forward": False})


def test_dsr_changes_the_encoder_update():
    """Same seed, same data: the encoder after one step differs between DrQ-only and DSR weights."""

    def encoder_after_step(weight: float) -> dict[str, th.Tensor]:
        model = small_model({"reward_weight": weight, "inverse_weight": weight, "forward_weight": weight}, seed=4)
        model.learn(41)
        return copy.deepcopy(model.policy.encoder.state_dict())

    zero, one = encoder_after_step(0.0), encoder_after_step(1.0)
    assert any(not th.equal(zero[k], one[k]) for k in zero)


def test_save_load_round_trips_heads_optimizer_and_config(tmp_path):
    model = small_model("reference", seed=5)
    model.learn(70)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = DrQDSR.load(tmp_path / "model.zip", env=PixelPointMassEnv(size=24))
    assert loaded.dsr_config == model.dsr_config == DSRConfig.from_preset("reference")
    for name in ("dsr_heads", "previous_actor", "policy"):
        a, b = getattr(model, name).state_dict(), getattr(loaded, name).state_dict()
        assert a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a), name
    state_a, state_b = model.dsr_optimizer.state_dict()["state"], loaded.dsr_optimizer.state_dict()["state"]
    assert state_a.keys() == state_b.keys() and all(
        th.equal(state_a[k]["exp_avg"], state_b[k]["exp_avg"]) for k in state_a
    )
    # Without its buffer a resumed model waits for the first full window instead of failing.
    updates = loaded._n_updates
    loaded.learn(10, reset_num_timesteps=False)
    assert 0 < loaded._n_updates - updates < 10
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.size() == model.replay_buffer.size()
    updates = loaded._n_updates
    loaded.learn(10, reset_num_timesteps=False)
    assert loaded._n_updates - updates == 10


def test_refuses_a_buffer_without_windows():
    with pytest.raises(TypeError, match="windows"):
        small_model(replay_buffer_class=ReplayBuffer)


def test_unknown_preset_lists_the_choices():
    with pytest.raises(ValueError, match="paper"):
        small_model("papr")


def test_non_finite_loss_names_the_term_and_step():
    class NanRewardEnv(PixelPointMassEnv):
        def step(self, action):
            obs, _, terminated, truncated, info = super().step(action)
            return obs, float("nan"), terminated, truncated, info

    model = small_model(env=NanRewardEnv(size=24))
    with pytest.raises(FloatingPointError, match=r"'(critic_loss|dsr_\w+)'.*step 0"):
        model.learn(60)
