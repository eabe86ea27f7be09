"""DSRConfig (sb3_dsr/drq_dsr/config.py): the presets, validation and refused combinations."""

from __future__ import annotations

import dataclasses
import pickle

import pytest

from sb3_dsr.drq_dsr.config import CHOICES, PRESETS, DSRConfig


def test_presets_differ_in_exactly_the_listed_fields() -> None:
    paper, reference = DSRConfig.from_preset("paper"), DSRConfig.from_preset("reference")
    assert paper == DSRConfig()
    differences = {key: value for key, value in reference.to_dict().items() if getattr(paper, key) != value}
    assert differences == PRESETS["reference"]
    assert (paper.seq_len, paper.n_freqs, paper.hidden_dim, paper.dynamics_hidden_dim) == (3, 20, 512, 1024)
    assert (paper.window_length, paper.n_latents, paper.effective_reward_seq_len) == (3, 4, 3)
    assert (reference.window_length, reference.n_latents, reference.effective_reward_seq_len) == (4, 4, 4)
    assert DSRConfig.from_preset("paper", seq_len=5).n_latents == 6


def test_both_presets_step_the_encoder_separately_and_joint_stays_an_option() -> None:
    # Algorithm 1 trains the actor-critic, then the auxiliary task; the authors' code keeps two encoder optimizers.
    assert DSRConfig.from_preset("paper").encoder_update == "separate"
    assert DSRConfig.from_preset("reference").encoder_update == "separate"
    assert "encoder_update" not in PRESETS["reference"]
    assert DSRConfig.from_preset("paper", encoder_update="joint").encoder_update == "joint"
    assert CHOICES["encoder_update"][0] == "separate"  # the first choice is the paper preset's


def test_kl_steps_and_target_positions_follow_the_objective() -> None:
    assert DSRConfig().kl_steps == (3,) == DSRConfig().target_positions  # eq. 8: one KL at t+T
    assert DSRConfig(forward_objective="one_and_seq", seq_len=4).kl_steps == (1, 4)
    assert DSRConfig.from_preset("reference").target_positions == ()  # online targets
    assert DSRConfig(use_inverse=False, use_forward=False).kl_steps == ()


def test_construction_helpers() -> None:
    assert DSRConfig.coerce(None) == DSRConfig()
    assert DSRConfig.coerce("reference") == DSRConfig.from_preset("reference")
    cfg = DSRConfig.coerce({"preset": "reference", "distance": "mse", "lr": 1})
    assert cfg.distance == "mse" and cfg.overshooting == "reference" and cfg.lr == 1.0 and isinstance(cfg.lr, float)
    assert DSRConfig.coerce(cfg) is cfg
    assert DSRConfig(**cfg.to_dict()) == cfg
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seq_len = 4  # type: ignore[misc]
    with pytest.raises(TypeError, match="preset name"):
        DSRConfig.coerce(3)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("overrides", "error", "match"),
    [
        ({"seq_len": 0}, ValueError, "seq_len must be >= 1"),
        ({"seq_len": 2.0}, TypeError, "seq_len must be an int"),
        ({"seq_len": 1}, ValueError, "seq_len must be >= 2 with use_forward=True"),
        ({"n_freqs": 1}, ValueError, "n_freqs"),
        ({"reward_weight": -1.0}, ValueError, "reward_weight must be >= 0"),
        ({"forward_weight": float("nan")}, ValueError, "forward_weight must be finite"),
        ({"lr": "5e-4"}, TypeError, "lr must be a number.*5.0e-4"),
        ({"lr": 0.0}, ValueError, "lr must be None"),
        ({"use_forward": 1}, TypeError, "use_forward must be True or False"),
        ({"encoder_tanh": "no"}, TypeError, "encoder_tanh must be None, True or False"),
        ({"distance": "l2"}, ValueError, r"distance must be one of \['mse', 'smooth_l1'\]"),
        ({"phase_distance": "cos"}, ValueError, "phase_distance must be one of"),
        ({"std_parameterization": "exp"}, ValueError, "std_parameterization must be one of"),
        ({"min_std": 0.0}, ValueError, "min_std must be in"),
        ({"adaptive_ema_tau": 0.0}, ValueError, "adaptive_ema_tau must be in"),
        ({"adaptive_c": 0.0}, ValueError, "adaptive_c must be > 0"),
        ({"adaptive_eps": 1.0}, ValueError, "adaptive_eps must be in"),
        ({"reward_discount": 0.0}, ValueError, "reward_discount must be in"),
        ({"reward_seq_len": 0}, ValueError, "reward_seq_len must be None"),
        ({"minibatches_per_step": 0}, ValueError, "minibatches_per_step must be >= 1"),
        ({"seq_lenn": 3}, ValueError, "unknown DSR option 'seq_lenn'. Did you mean 'seq_len'"),
    ],
)
def test_bad_values_name_the_field(overrides: dict, error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        DSRConfig.from_preset("paper", **overrides)


@pytest.mark.parametrize(
    ("preset", "overrides", "fix"),
    [
        ("paper", {"use_reward": False, "use_inverse": False, "use_forward": False}, "enable at least one"),
        (
            "paper",
            {"encoder_update": "joint", "adaptive_timing": "after_actor_update"},
            "use encoder_update='separate'",
        ),
        ("reference", {"encoder_update": "joint"}, "or adaptive_timing='before_actor_update'"),
        ("paper", {"forward_objective": "one_and_seq", "seq_len": 1}, "or pass use_forward=False"),
        ("paper", {"forward_objective": "one"}, r"forward_objective must be one of \['seq', 'one_and_seq'\]"),
    ],
)
def test_combinations_that_cannot_be_computed_are_refused_with_the_fix(preset: str, overrides: dict, fix: str) -> None:
    with pytest.raises(ValueError, match=fix):
        DSRConfig.from_preset(preset, **overrides)


def test_unknown_preset_lists_the_valid_ones_and_every_choice_builds() -> None:
    with pytest.raises(ValueError, match=r"valid presets: \['paper', 'reference'\]"):
        DSRConfig.from_preset("authors")
    for name, choices in CHOICES.items():
        for choice in choices:
            for preset in PRESETS:
                try:
                    DSRConfig.from_preset(preset, **{name: choice})
                except ValueError as error:  # only the documented combinations may be refused
                    assert "DSRConfig:" in str(error), (preset, name, choice, error)


def test_a_config_pickled_with_since_removed_options_loads_at_their_kept_value_and_is_refused_otherwise() -> None:
    """A model zip stores its DSRConfig pickled; zips saved before adaptive_rho, adaptive_per_sample and
    forward_objective='one' were removed still load when they hold the one value the code computes."""
    old = DSRConfig()
    old.__dict__.update(adaptive_rho="mean_of_ratios", adaptive_per_sample=True)  # a config of the old fields
    loaded = pickle.loads(pickle.dumps(old))
    assert loaded == DSRConfig() and sorted(vars(loaded)) == sorted(DSRConfig().to_dict())
    for removed in ({"adaptive_rho": "ratio_of_means"}, {"adaptive_per_sample": False}, {"forward_objective": "one"}):
        config = DSRConfig()
        config.__dict__.update(removed)
        with pytest.raises(ValueError, match=f"{next(iter(removed))}=.*no longer implemented"):
            pickle.loads(pickle.dumps(config))
