"""The dmcgb grid: its runs, and one of them through the runner at a tiny budget (clean training, SVEA)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sb3_dsr import SVEA
from sb3_dsr.experiments import runner
from sb3_dsr.experiments.grids import (
    ALGOS,
    DMCGB_EVAL_CONDITIONS,
    RunSpec,
    dmc_grid,
    driving_grid,
    grid,
    select,
)

ENV_ID = "DistractingDMC-walker-walk-v0"


def test_dmcgb_grid_trains_drq_svea_and_drq_dsr_on_clean_walker_walk_at_dmcgbs_budget():
    specs = grid("dmcgb")
    assert [(s.algo, s.env, s.seed) for s in specs] == [
        (algo, ENV_ID, seed) for seed in (0, 1, 2) for algo in ("drq", "svea", "drq_dsr")
    ]
    for spec in specs:
        assert spec.n_timesteps == 500_000 and spec.save_freq == 12_500  # 2M frames, a checkpoint every 50K
        env_kwargs = spec.args[spec.args.index("--env-kwargs") + 1 : spec.args.index("--eval-freq")]
        assert env_kwargs == ("action_repeat:4", "distraction:None")  # DMC-GB's repeat, the clean scene
        assert spec.args[spec.args.index("--eval-freq") + 1] == "10000"
    assert set(DMCGB_EVAL_CONDITIONS) == {"clean", "color_hard", "video_hard"}
    # SVEA is not one of the paper's baselines: the Table 1 and 2 grids do not run it
    assert "svea" not in ALGOS and all(spec.algo != "svea" for spec in dmc_grid() + driving_grid())


@pytest.mark.slow
def test_a_dmcgb_run_trains_svea_on_the_clean_scene_through_the_runner(tmp_path):
    """One run of the grid at its own settings (84x84, SVEA's batch 128, action repeat 4, no distraction), only
    the number of steps and the start of learning cut."""
    spec = next(s for s in grid("dmcgb") if (s.algo, s.seed) == ("svea", 0))
    params = spec.args.index("-params") + 1  # one -params group: rl-zoo3 keeps the last one given
    args = (*spec.args[:params], "learning_starts:20", *spec.args[params:], "--eval-freq", "24", "--eval-episodes", "1")
    tiny = RunSpec(spec.algo, spec.env, spec.seed, 24, 24, args)
    outcome = runner.run_grid([tiny], tmp_path / "logs", device="cpu", results=tmp_path / "results")[0]
    assert outcome.error is None and outcome.num_timesteps == 24
    directory = runner.run_dir(tmp_path / "logs", tiny)
    run = json.loads((directory / "sb3_dsr_run.json").read_text())
    assert run["env_kwargs"] == {"action_repeat": 4, "distraction": None}
    # Evaluated on the clean scene (rl-zoo3's evaluations.npz) and under both DMC-GB modes, same reset seeds.
    collected = runner.results_dir(tmp_path / "results", tiny)
    seeds = []
    for name in ("evaluations.npz", "evaluations_color_hard.npz", "evaluations_video_hard.npz"):
        with np.load(collected / name) as evaluations:
            assert evaluations["timesteps"].tolist() == [24] and evaluations["results"].shape == (1, 1)
            seeds.append(evaluations["reset_seeds"].tolist())
    assert seeds[0] == seeds[1] == seeds[2]
    model = SVEA.load(directory / f"{ENV_ID}.zip", device="cpu")
    assert model.observation_space.shape == (9, 84, 84) and model.batch_size == 128 and model._n_updates > 0


def _args_after(args: tuple[str, ...], flag: str) -> list[str]:
    start = args.index(flag) + 1
    end = next((i for i in range(start, len(args)) if args[i].startswith("-")), len(args))
    return list(args[start:end])


def test_gen_grid_is_its_protocol():
    specs = grid("gen")
    assert [(s.algo, s.env, s.seed) for s in specs] == [("drq", "DistractingDMC-finger-spin-v0", 0)] + [
        (algo, ENV_ID, seed) for seed in range(5) for algo in ("drq_dsr", "drq")
    ]
    for spec in specs:
        assert spec.n_timesteps == 25_000  # 50K frames at action repeat 2
        assert spec.args.count("-params") == 1  # rl-zoo3 keeps only the last -params group
        assert _args_after(spec.args, "--env-kwargs") == [
            "action_repeat:2", "size:64", "distraction:'hard'", "protocol:'paper'", "videos:'train'",
        ]  # fmt: skip
        params = dict(p.split(":", 1) for p in _args_after(spec.args, "-params"))
        assert params["batch_size"] == "32" and "precision='bf16'" in params["policy_kwargs"]
        assert eval(params["eval_conditions"]) == {"train": 10, "clean": 5, "dcs_hard": 5}
        assert _args_after(spec.args, "--eval-freq") == ["5000"] and _args_after(spec.args, "--eval-episodes") == ["10"]


def _pilot_result(results, final_train_return: float, finished: bool = True) -> None:
    from sb3_dsr.experiments.grids import finger_spin_pilot

    pilot, _ = finger_spin_pilot(None)
    folder = results / pilot.name
    folder.mkdir(parents=True, exist_ok=True)
    returns = np.array([[0.0, 2.0], [final_train_return - 1.0, final_train_return + 1.0]])
    np.savez(
        folder / "evaluations_train.npz", timesteps=[5000, 10000], results=returns, ep_lengths=np.full((2, 2), 500)
    )
    if finished:
        (folder / "runner.json").write_text(json.dumps({"status": "done", "spec": pilot.to_dict()}))


@pytest.mark.parametrize(
    ("final", "finished", "joins"), [(99.5, True, False), (100.0, True, True), (300.0, False, False)]
)
def test_finger_spin_joins_the_gen_grid_only_once_the_finished_pilot_reaches_100(tmp_path, final, finished, joins):
    _pilot_result(tmp_path, final, finished)
    finger = [(s.algo, s.seed) for s in grid("gen", str(tmp_path)) if "finger-spin" in s.env]
    expected = [("drq", 0)] + (
        [("drq_dsr", 0), ("drq_dsr", 1), ("drq", 1), ("drq_dsr", 2), ("drq", 2)] if joins else []
    )
    assert finger == expected  # the pilot is DrQ's seed 0


def test_the_runner_refuses_a_bf16_grid_where_bf16_is_not_native(monkeypatch):
    import sb3_dsr.drq.policies as policies

    assert runner.precision_mismatch("mini", None) is None  # mini fixes no precision
    monkeypatch.setattr(policies, "cpu_has_native_bf16", lambda: False)  # this machine's CPU may have it
    message = runner.precision_mismatch("gen", "cpu")
    assert message is not None and "no native bf16" in message and "'gen'" in message
    with pytest.raises(SystemExit):
        runner.main(["gen", "--device", "cpu", "--root", "unused", "--no-results"])


def _last_params(args: tuple[str, ...]) -> list[str]:
    """The -params group rl-zoo3 applies: the last one given, up to the next flag."""
    start = len(args) - 1 - args[::-1].index("-params")
    group = []
    for value in args[start + 1 :]:
        if value.startswith("--"):
            break
        group.append(value)
    return group


def test_update_order_grid_runs_drq_and_both_update_orders_in_fp32_each_in_its_own_folders():
    from sb3_dsr.experiments.layout import results_dir, run_dir

    specs = grid("update_order")
    assert [(s.label, s.seed) for s in specs] == [
        (label, seed) for seed in (0, 1, 2) for label in ("drq_dsr", "drq_dsr-joint", "drq")
    ]
    for spec in specs:
        params = _last_params(spec.args)
        assert "batch_size:32" in params and any("precision='fp32'" in value for value in params)
        dsr = [value for value in params if value.startswith("dsr_kwargs:")]
        # The paper preset (separate update) comes from the YAML; the variant alone names the joint one.
        assert dsr == (["dsr_kwargs:dict(preset='paper', encoder_update='joint')"] if spec.variant else [])
        assert spec.n_timesteps == 3_000 and "size:64" in spec.args
        assert ("variant" in spec.to_dict()) == (spec.variant is not None)  # older records read as before
    by_seed = [s for s in specs if s.seed == 0]
    assert len({run_dir("root", s) for s in by_seed}) == 3 and len({results_dir("r", s) for s in by_seed}) == 3
    assert [s.label for s in select(specs, algos=["drq_dsr-joint"])] == ["drq_dsr-joint"] * 3
    assert {s.label for s in select(specs, algos=["drq_dsr"])} == {"drq_dsr", "drq_dsr-joint"}


def test_dmc_terms_grid_is_update_orders_paper_run_with_the_forward_term_off():
    """The references are update_order's runs, so every setting but the variant's dsr_kwargs must be theirs."""
    from sb3_dsr.experiments.layout import results_dir

    terms = grid("dmc_terms")
    paper = {s.seed: s for s in grid("update_order") if s.label == "drq_dsr"}
    assert [(s.label, s.seed) for s in terms] == [("drq_dsr-no_forward", seed) for seed in (0, 1, 2)]
    for spec in terms:
        reference = paper[spec.seed]
        extra = [a for a in spec.args if a not in reference.args]
        assert extra == ["dsr_kwargs:dict(preset='paper', use_forward=False)"]
        assert (spec.env, spec.n_timesteps, spec.save_freq) == (
            reference.env,
            reference.n_timesteps,
            reference.save_freq,
        )
        assert results_dir("r", spec) != results_dir("r", reference)
