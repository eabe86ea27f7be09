"""The grid runner: a run killed with SIGKILL resumes from its last checkpoint and ends like an uninterrupted
one; finished runs are collected into the results tree (no checkpoints, no buffers) and skipped from it alone;
torn checkpoints are never used; the Ray path runs on a local Ray instance."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.monitor import load_results
from stable_baselines3.common.save_util import load_from_pkl

from envs.toy import PixelPointMassEnv
from sb3_dsr import DrQ, DrQDSR
from sb3_dsr.analysis.state_matched import load_state_matched_latents
from sb3_dsr.analysis.tsne import load_latents, pair_distance_ratio
from sb3_dsr.drq.policies import resolve_autocast_dtype
from sb3_dsr.experiments import evidence, report, runner
from sb3_dsr.experiments.grids import RunSpec, grid, select
from sb3_dsr.zoo import provenance
from sb3_dsr.zoo.callbacks import CHECKPOINT_MANIFEST, ResumableCheckpointCallback, latest_checkpoint
from sb3_dsr.zoo.conditions import DEFAULT_EVAL_SEED
from tests.subprocesses import TINY_DMC_ENV, TINY_NET

th.set_num_threads(1)
ENV_ID = "DistractingDMC-reacher-easy-v0"
TINY = (
    "--env-kwargs", *TINY_DMC_ENV,
    "-params", "batch_size:16", "buffer_size:1000", "learning_starts:100",
    TINY_NET,
    "--eval-freq", "100", "--eval-episodes", "1",
)  # fmt: skip
N, SAVE_FREQ = 400, 100
#: The killed and resumed run also evaluates the built-in conditions, one episode each (as the test env): in the same
#: -params as TINY's, since a second -params would replace the first.
CONDITIONS = "eval_conditions:dict(train=1, clean=1, dcs_hard=1)"
PARAMS_END = TINY.index("--eval-freq")
TINY_CONDITIONS = (*TINY[:PARAMS_END], CONDITIONS, *TINY[PARAMS_END:])
CONDITION_FILES = ("evaluations_train.npz", "evaluations_clean.npz", "evaluations_dcs_hard.npz")
SPEC = RunSpec("drq_dsr", ENV_ID, seed=5, n_timesteps=N, save_freq=SAVE_FREQ, args=TINY_CONDITIONS)
DRQ_SPEC = RunSpec("drq", ENV_ID, seed=5, n_timesteps=N, save_freq=SAVE_FREQ, args=TINY)
TINY_PROBE = {"episodes": 2, "max_steps": 15, "n_states": 12, "n_backgrounds": 3, "set_episodes": 2, "set_states": 4}
TINY_TSNE = {"n_states": 30, "episodes": 1, "max_steps": 15}


def manifest(directory: Path) -> dict | None:
    try:
        return json.loads((directory / CHECKPOINT_MANIFEST).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


@pytest.fixture(scope="module")
def grid_runs(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One uninterrupted run and, beside it, the same run SIGKILLed after a checkpoint and then resumed (and
    collected into a results tree)."""
    base = tmp_path_factory.mktemp("grid")
    straight, killed, results = base / "straight", base / "killed", base / "results"
    with ThreadPoolExecutor(max_workers=1) as pool:
        uninterrupted = pool.submit(runner.execute_run, straight, SPEC, 1, True)  # keep the buffer to check it
        command, action = runner.command_for(killed, SPEC)
        assert action == "started"
        process = subprocess.Popen(
            command, env=runner.child_environment(1), start_new_session=True,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        directory = runner.run_dir(killed, SPEC)
        deadline = time.monotonic() + 400
        while (manifest(directory) or {}).get("num_timesteps", 0) < 2 * SAVE_FREQ:
            assert process.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, "no checkpoint in time"
            time.sleep(0.05)
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
        at_kill = manifest(directory)
        evaluations_at_kill = {}
        for name in ("evaluations.npz", *CONDITION_FILES):
            with np.load(directory / name) as evaluations:
                evaluations_at_kill[name] = {key: evaluations[key].copy() for key in evaluations.files}
        straight_result = uninterrupted.result(timeout=600)
    resume_command, _ = runner.command_for(killed, SPEC, threads=2)
    resumed_result = runner.run_grid([SPEC], killed, keep_replay_buffers=True, results=results)[0]
    return {
        "straight": straight,
        "killed": killed,
        "results": results,
        "straight_result": straight_result,
        "resumed_result": resumed_result,
        "at_kill": at_kill,
        "evaluations_at_kill": evaluations_at_kill,
        "resume_command": resume_command,
    }


@pytest.mark.slow
def test_killed_run_resumes_to_the_same_end_as_an_uninterrupted_one(grid_runs):
    straight_dir = runner.run_dir(grid_runs["straight"], SPEC)
    killed_dir = runner.run_dir(grid_runs["killed"], SPEC)
    checkpoint = grid_runs["at_kill"]["num_timesteps"]
    assert SAVE_FREQ * 2 <= checkpoint < N  # killed mid-way
    assert grid_runs["straight_result"].action == "started"
    resumed = grid_runs["resumed_result"]
    assert resumed.error is None, resumed.error
    # Resumed from the last checkpoint committed before the kill: at most one interval of work was lost.
    assert resumed.action == f"resumed from {checkpoint}"
    assert grid_runs["resume_command"][-4:] == ["resume", str(killed_dir), "--num-threads", "2"]  # the runner's threads
    for directory in (straight_dir, killed_dir):
        assert runner.final_timesteps(directory / f"{ENV_ID}.zip") == N
        assert json.loads((directory / runner.DONE_FILE).read_text())["num_timesteps"] == N
    for name in ("evaluations.npz", *CONDITION_FILES):  # rl-zoo3's test-video evaluations and each condition's
        with np.load(straight_dir / name) as a, np.load(killed_dir / name) as b:
            assert list(a["timesteps"]) == list(b["timesteps"]) == list(range(SAVE_FREQ, N + 1, 100)), name
            before = grid_runs["evaluations_at_kill"][name]
            kept = before["timesteps"] <= checkpoint
            np.testing.assert_array_equal(b["results"][: kept.sum()], before["results"][kept])  # history continued
            # One spec, one seed, one thread: the uninterrupted run made the very evaluations the killed one had made
            # by then (runs are reproducible on one machine, which is what lets a lost run be made again exactly).
            np.testing.assert_array_equal(a["results"][: kept.sum()], before["results"][kept])
            # Every evaluation of every condition resets its episode with the same seed, before and after the resume.
            np.testing.assert_array_equal(b["reset_seeds"], np.full((N // 100, 1), DEFAULT_EVAL_SEED))
    run = json.loads((killed_dir / "sb3_dsr_run.json").read_text())
    assert [segment["start"] for segment in run["segments"]] == [0, checkpoint]
    # Each segment says where it ran: this machine, these versions, the encoder precision "auto" chose here.
    expected_dtype = str(resolve_autocast_dtype("auto", th.device("cpu")) or th.float32)
    for segment in run["segments"]:
        machine = segment["machine"]
        assert machine["cpu"] == provenance.cpu_model() and machine["torch"] == th.__version__
        assert machine["torch_threads"] == 1 and machine["device"] == "cpu"
        assert machine["encoder_dtype"] == expected_dtype.removeprefix("torch.")
        assert machine["code_revision"] == provenance.code_revision()
    assert run["segments"][1]["machine"]["recorded"] >= run["segments"][0]["machine"]["recorded"]
    checkpoints = sorted(p.name for p in straight_dir.glob("rl_model_*_steps.zip"))
    assert checkpoints == sorted(p.name for p in killed_dir.glob("rl_model_*_steps.zip"))
    # Only the newest replay buffer is kept, and the resumed run's holds the transitions from before the kill.
    buffers = {d: list(d.glob("rl_model_replay_buffer_*_steps.pkl")) for d in (straight_dir, killed_dir)}
    assert all(len(files) == 1 for files in buffers.values())
    for directory, files in buffers.items():
        assert load_from_pkl(files[0]).size() == N, directory
    # The monitor rows of the killed segment that end after the checkpoint are dropped, the others kept.
    episodes = load_results(str(killed_dir))
    assert len(episodes) >= 1 and episodes["l"].sum() <= N
    kept_rows = (killed_dir / "0.from-0.monitor.csv").read_text().splitlines()[2:]
    assert sum(int(row.split(",")[1]) for row in kept_rows) <= checkpoint


@pytest.mark.slow
def test_finished_run_is_collected_without_checkpoints_and_skipped_from_the_results_alone(grid_runs, tmp_path):
    killed_dir, results = runner.run_dir(grid_runs["killed"], SPEC), grid_runs["results"]
    collected = runner.results_dir(results, SPEC)
    assert collected == results / "drq_dsr" / ENV_ID / "seed_5"
    names = sorted(str(p.relative_to(collected)) for p in collected.rglob("*") if p.is_file())
    assert names == sorted(
        ["evaluations.npz", *CONDITION_FILES, "sb3_dsr_run.json", runner.DONE_FILE, "0.monitor.csv",
         "0.from-0.monitor.csv", f"{ENV_ID}/config.yml", f"{ENV_ID}/args.yml", f"{ENV_ID}/command.txt"]
    )  # fmt: skip
    assert (collected / "evaluations.npz").read_bytes() == (killed_dir / "evaluations.npz").read_bytes()
    # The results tree alone makes the run done: a fresh log root (another machine) runs nothing.
    fresh = tmp_path / "fresh-logs"
    assert runner.run_status(fresh, SPEC, results) == ("collected", N)
    (skipped,) = runner.run_grid([SPEC], fresh, results=results)
    assert (skipped.action, skipped.num_timesteps, skipped.error) == ("skipped", N, None)
    assert not list(fresh.rglob("*.log"))
    # The report reads the results tree's layout, and shows each condition's final evaluation.
    (found,) = report.find_runs([results])
    assert (found.algo, found.env, found.seed, found.action_repeat) == ("drq_dsr", ENV_ID, 5, 8)
    text = report.write_report([results], tmp_path / "report", reps=200).read_text()
    assert "## Evaluation conditions" in text and "missing:" not in text
    for name in ("train", "test", "clean", "dcs_hard"):
        with np.load(collected / ("evaluations.npz" if name == "test" else f"evaluations_{name}.npz")) as logged:
            final = logged["results"][-1].mean()
        assert f"| {ENV_ID} | drq_dsr | {name} | 1 | {final:.1f} |" in text
    # A run folder that lacks a condition is reported as such.
    incomplete = tmp_path / "incomplete"
    shutil.copytree(collected, incomplete / "drq_dsr" / ENV_ID / "seed_5")
    (incomplete / "drq_dsr" / ENV_ID / "seed_5" / "evaluations_clean.npz").unlink()
    text = report.write_report([incomplete], tmp_path / "report-incomplete", reps=200).read_text()
    assert f"| {ENV_ID} | drq_dsr | clean | 0 | n/a | n/a |" in text
    assert "- missing: drq_dsr DistractingDMC-reacher-easy-v0 seed 5 (" in text and "evaluations_clean.npz" in text
    # A finished run not yet in the results tree is collected, not trained again.
    other = tmp_path / "results-2"
    (copied,) = runner.run_grid([SPEC], grid_runs["straight"], results=other)
    assert copied.action == "collected" and (runner.results_dir(other, SPEC) / runner.DONE_FILE).is_file()


@pytest.mark.slow
def test_finished_runs_are_skipped_and_specs_must_match(grid_runs):
    root = grid_runs["straight"]
    log = runner.run_dir(root, SPEC).parent / f"{ENV_ID}_1.log"
    size = log.stat().st_size
    (result,) = runner.run_grid([SPEC], root)
    assert (result.action, result.num_timesteps, result.error) == ("skipped", N, None)
    assert log.stat().st_size == size  # nothing was started
    changed = RunSpec(SPEC.algo, SPEC.env, SPEC.seed, n_timesteps=N + 100, save_freq=SAVE_FREQ, args=TINY)
    (failed,) = runner.run_grid([changed], root)
    assert failed.action == "failed" and "different specification" in failed.error
    with pytest.raises(ValueError, match="share one directory"):
        runner.run_grid([SPEC, SPEC], root)
    import fcntl

    with open(log.with_suffix(".lock"), "w") as lock:  # another runner busy with this run
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        (busy,) = runner.run_grid([SPEC], root)
    assert busy.action == "failed" and "another process" in busy.error


def test_only_the_last_committed_checkpoint_is_used_never_torn_or_incomplete_ones(tmp_path):
    env = PixelPointMassEnv(size=24)
    model = DrQ("CnnPolicy", env, buffer_size=500, batch_size=8, learning_starts=10, policy_kwargs=dict(net_arch=[16]))
    callback = ResumableCheckpointCallback(save_freq=20, save_path=str(tmp_path))
    model.learn(60, callback=callback)
    checkpoint = latest_checkpoint(tmp_path)
    assert checkpoint is not None and checkpoint.num_timesteps == 60
    assert [p.name for p in tmp_path.glob("*replay_buffer*")] == ["rl_model_replay_buffer_60_steps.pkl"]
    assert len(list(tmp_path.glob("rl_model_*_steps.zip"))) == 3  # every model checkpoint is kept
    # A kill between the files and the manifest: the new files are not a checkpoint.
    model.save(tmp_path / "rl_model_80_steps.zip")
    (tmp_path / ".rl_model_replay_buffer_80_steps.pkl.tmp-1").write_bytes(b"half a buffer")
    assert latest_checkpoint(tmp_path).num_timesteps == 60
    # A checkpoint whose files are gone, or a damaged manifest, is no checkpoint.
    (tmp_path / "rl_model_replay_buffer_60_steps.pkl").unlink()
    assert latest_checkpoint(tmp_path) is None
    (tmp_path / CHECKPOINT_MANIFEST).write_text('{"num_timesteps": 6')
    assert latest_checkpoint(tmp_path) is None


@pytest.mark.slow
def test_grid_on_a_local_ray_instance_finishes_its_run_and_drops_the_buffer(tmp_path):
    pytest.importorskip("ray", reason="Ray is the optional extra sb3-dsr[ray]")
    spec = RunSpec("drq", ENV_ID, seed=6, n_timesteps=150, save_freq=100, args=(*TINY, "--eval-freq", "-1"))
    (result,) = runner.run_grid([spec], tmp_path, jobs=1, threads=1, ray_address="local")
    assert result.error is None, result.error
    assert (result.action, result.num_timesteps) == ("started", 150)
    directory = runner.run_dir(tmp_path, spec)
    assert runner.run_status(tmp_path, spec) == ("done", 150)
    assert latest_checkpoint(directory) is None  # done: the buffer checkpoint was deleted (not needed any more)
    assert (directory / "rl_model_100_steps.zip").is_file() and not list(directory.glob("*replay_buffer*"))


def test_resume_refuses_a_folder_without_run_file_or_checkpoint_and_says_why(tmp_path, capsys):
    from sb3_dsr import zoo
    from sb3_dsr.zoo.cli import main

    assert main(["resume", str(tmp_path)]) == 2
    assert "not an sb3-dsr run directory" in capsys.readouterr().err
    run = {"algo": "drq", "env": ENV_ID, "argv": ["--algo", "drq"], "cwd": str(tmp_path), "seed": 0, "n_timesteps": 10}
    (tmp_path / zoo.RUN_FILE).write_text(json.dumps(run))
    with pytest.raises(zoo.ResumeError, match="no complete checkpoint"):
        zoo.resume(tmp_path)


@pytest.mark.slow
def test_evidence_step_probes_each_finished_run_once_and_sets_the_algorithms_side_by_side(grid_runs, tmp_path):
    root, results = grid_runs["straight"], tmp_path / "results"  # DrQDSR is finished in root, DrQ not yet
    specs = [SPEC, DRQ_SPEC]
    tsne_name = f"tsne {ENV_ID} seed 5 (drq, drq_dsr)"
    plan = {step.name: step.state for step in evidence.plan_evidence(specs, root, results)}
    assert plan == {
        f"probe {SPEC.name}": "todo",
        f"latents {SPEC.name}": "todo",
        f"probe {DRQ_SPEC.name}": "waiting",
        f"latents {DRQ_SPEC.name}": "waiting",
        tsne_name: "waiting",
    }

    # One runner per algorithm, as on a 2-core machine: each run's probe and latents right after it, and the t-SNE
    # drawn by whichever runner brings in the last latents of the pair (it pairs across the whole grid).
    tiny = {"probe": TINY_PROBE, "tsne": TINY_TSNE}
    outcomes = [
        *runner.run_grid([SPEC], root, results=results, evidence=tiny, evidence_specs=specs),
        *runner.run_grid([DRQ_SPEC], root, results=results, evidence=tiny, evidence_specs=specs),
    ]
    assert [(o.action, o.error) for o in outcomes] == [("collected", None), ("started", None)]
    assert outcomes[0].evidence == f"evidence: probe {SPEC.name}; latents {SPEC.name}"
    assert outcomes[1].evidence == f"evidence: probe {DRQ_SPEC.name}; latents {DRQ_SPEC.name}; {tsne_name}"
    for spec in specs:
        result = json.loads(evidence.probe_path(results, spec).read_text())
        assert (result["model"]["algo"], result["model"]["num_timesteps"], result["env"]) == (spec.algo, N, ENV_ID)
        assert result["settings"]["episodes_per_set"] == 2 and result["env_kwargs"]["size"] == 48  # the run's own
        assert set(result["probe"]) == set(result["invariance"]) == {"trained", "init"}
        assert evidence.probe_path(results, spec).with_suffix(".md").is_file()
        # The fixed state set's latents beside it (the same states for both algorithms).
        assert result["state_matched"]["latents_file"] == evidence.STATE_MATCHED_FILE
        saved = load_state_matched_latents(evidence.state_matched_path(results, spec))
        assert saved["meta"]["model"]["algo"] == spec.algo and len(saved["latents"]["trained"]["test"]) == 8
    fingerprints = {
        json.loads(evidence.probe_path(results, spec).read_text())["state_matched"]["set"]["fingerprint"]
        for spec in specs
    }
    assert len(fingerprints) == 1
    png, stats_path = evidence.tsne_paths(results, ENV_ID, 5)
    stats = json.loads(stats_path.read_text())
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert list(stats["panels"]) == ["drq", "drq_dsr"] and stats["states"] == 30 and stats["run_seed"] == 5
    for spec in specs:  # each run's own policy's states beside the random-action ones, saved with the model's class
        latents = load_latents(evidence.latents_path(results, spec))
        assert latents["z_train"].shape == latents["z_test"].shape and len(latents["z_train"]) == 30
        assert set(latents["sources"]) == {"policy", "random"} and latents["label"] == spec.algo
        assert latents["class"] == {"drq": "DrQ", "drq_dsr": "DrQDSR"}[spec.algo]
        panel = stats["panels"][spec.algo]
        ratio = pair_distance_ratio(latents["z_train"], latents["z_test"], stats["seed"])
        assert panel["pair_distance_ratio"] == pytest.approx(ratio)

    # Run again: everything is in the results tree, nothing is redone.
    before = {path: path.stat().st_mtime_ns for path in results.rglob("*") if path.is_file()}
    lines: list[str] = []
    again = evidence.run_evidence(specs, root, results, TINY_PROBE, TINY_TSNE, log=lines.append)
    assert {step.state for step in again} == {"done"} and lines == []
    assert {path: path.stat().st_mtime_ns for path in results.rglob("*") if path.is_file()} == before

    # The figure needs only the latents: on another machine (no models, no log root) it is drawn again.
    png.unlink()
    stats_path.unlink()
    elsewhere = tmp_path / "another_machine_logs"
    plan = {step.name: step.state for step in evidence.plan_evidence(specs, elsewhere, results)}
    assert plan[tsne_name] == "todo" and {plan[name] for name in plan if name != tsne_name} == {"done"}
    evidence.run_evidence(specs, elsewhere, results, TINY_PROBE, TINY_TSNE, log=lines.append)
    redrawn = json.loads(stats_path.read_text())
    assert png.is_file() and redrawn["runs"] == stats["runs"]
    assert {k: v["pair_distance_ratio"] for k, v in redrawn["panels"].items()} == {
        k: v["pair_distance_ratio"] for k, v in stats["panels"].items()
    }

    # The report shows each run's probe numbers as written, and the t-SNE figure.
    text = report.write_report([results], tmp_path / "report", reps=200).read_text()
    dsr = json.loads(evidence.probe_path(results, SPEC).read_text())
    qpos = dsr["probe"]["trained"]["targets"]["qpos"]["test_transfer"]
    share = dsr["invariance"]["trained"]["test_videos"]
    row = next(line for line in text.splitlines() if line.startswith(f"| {ENV_ID} | drq_dsr | trained | 1 |"))
    assert f"| {qpos:.3f} |" in row and f"| {share:.3f} |" in row
    assert any(line.startswith(f"| {ENV_ID} | drq | random init | 1 |") for line in text.splitlines())
    assert (tmp_path / "report" / f"tsne_{png.stem}.png").is_file() and f"tsne_{png.stem}.png" in text
    assert any(line.startswith(f"| {ENV_ID} | 5 | drq_dsr | ") for line in text.splitlines())  # the run seed


def test_evidence_dry_run_lists_waiting_steps_and_refuses_an_unknown_grid(tmp_path, capsys):
    args = ["--root", str(tmp_path / "logs"), "--results", str(tmp_path / "results"), "--dry-run"]
    assert evidence.main(["smoke", *args]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 4 + 4 + 2  # a probe and latents per run (2 seeds x 2 algorithms), a t-SNE per seed
    per_run = [line for line in out if "tsne" not in line]
    assert len(per_run) == 8 and all(line.startswith("waiting") and "not finished (new)" in line for line in per_run)
    assert all("waits for the latents of drq, drq_dsr" in line for line in out if "tsne" in line)
    assert not (tmp_path / "results").exists()  # a dry run writes nothing
    # One algorithm's steps: its probes and latents only, but its t-SNE figures still pair it with the other.
    assert evidence.main(["smoke", "--algos", "drq_dsr", *args]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 * 2 + 2 and all("drq/" not in line for line in out if "tsne" not in line)
    assert all("waits for the latents of drq, drq_dsr" in line for line in out if "tsne" in line)
    assert evidence.main(["nosuchgrid", *args]) == 2
    assert "Unknown grid 'nosuchgrid'" in capsys.readouterr().err


def test_runs_are_selected_by_algorithm_task_and_seed_and_a_name_not_in_the_grid_is_an_error(tmp_path, capsys):
    mini = grid("mini")
    walker = select(mini, algos=["drq"], envs=["walker-stand"], seeds=[1, 2])
    assert [(s.algo, s.env, s.seed) for s in walker] == [("drq", "DistractingDMC-walker-stand-v0", 1),
                                                          ("drq", "DistractingDMC-walker-stand-v0", 2)]  # fmt: skip
    assert select(mini, envs=["DistractingDMC-reacher-easy-v0"]) == [s for s in mini if "reacher" in s.env]
    assert select(mini) == mini
    for kwargs, named in (({"algos": ["dqr"]}, "--algos dqr"), ({"envs": ["walker-walk"]}, "walker-walk"),
                          ({"seeds": [7]}, "--seeds 7")):  # fmt: skip
        with pytest.raises(ValueError, match=named):
            select(mini, **kwargs)
    args = ["--root", str(tmp_path / "logs"), "--results", str(tmp_path / "results"), "--dry-run"]
    assert runner.main(["mini", "--envs", "walker-stand", "--seeds", "0", *args]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| drq")]
    assert sorted(rows) == sorted(
        f"| {a}/DistractingDMC-walker-stand-v0/seed_0 | 12500 | new |  |" for a in ("drq", "drq_dsr")
    )
    with pytest.raises(SystemExit):
        runner.main(["mini", "--envs", "cheetah-run", *args])
    assert "--envs DistractingDMC-cheetah-run-v0: not in this grid" in capsys.readouterr().err
    assert evidence.main(["mini", "--algos", "curl", *args]) == 2
    assert "--algos curl: not in this grid; it has drq, drq_dsr" in capsys.readouterr().err


@pytest.mark.slow
def test_table1_grid_runs_at_its_own_settings_on_the_device_it_is_given(tmp_path):
    """The paper-scale path (the dmc grid: 84x84, batch 256, the YAML's 500K frames) at a tiny budget: only the
    number of steps and the start of learning are cut, so the run makes a few batch-256 updates."""
    specs = grid("dmc")
    assert len(specs) == 6 * 3 * 4 and {s.n_timesteps for s in specs} == {None}  # the YAML's budget
    table1 = next(s for s in specs if (s.algo, s.env, s.seed) == ("drq_dsr", ENV_ID, 0))
    tiny = RunSpec(table1.algo, table1.env, table1.seed, 24, 24, (*table1.args, "-params", "learning_starts:20"))
    command, _ = runner.command_for(tmp_path, tiny, threads=1, device="cpu")
    assert command[command.index("--device") + 1] == "cpu"
    outcome = runner.run_grid([tiny], tmp_path / "logs", device="cpu", results=tmp_path / "results")[0]
    assert outcome.error is None and outcome.num_timesteps == 24
    directory = runner.run_dir(tmp_path / "logs", tiny)
    command_line = (directory / ENV_ID / "command.txt").read_text()
    assert "--device cpu" in command_line
    config = (directory / ENV_ID / "config.yml").read_text()
    assert "batch_size\n    - 256" in config or "batch_size: 256" in config
    run = json.loads((directory / "sb3_dsr_run.json").read_text())
    assert "size" not in (run.get("env_kwargs") or {})  # the registered 84x84 frames
    model = DrQDSR.load(directory / f"{ENV_ID}.zip", device="cpu")
    assert model.observation_space.shape == (9, 84, 84) and model.batch_size == 256 and model._n_updates > 0


def test_a_failed_evidence_step_is_reported_with_the_run_not_raised(tmp_path):
    """The run is finished and collected; a probe that cannot run (here: the model file is gone) says why."""
    root, results = tmp_path / "logs", tmp_path / "results"
    directory = runner.run_dir(root, SPEC)
    directory.mkdir(parents=True)
    (directory / runner.DONE_FILE).write_text(json.dumps({"status": "done", "spec": SPEC.to_dict()}))
    text = evidence.evidence_after_run([SPEC], SPEC, root, results)
    assert text.startswith("evidence step failed (ProbeInputError") and "make evidence" in text
    assert not evidence.probe_path(results, SPEC).exists()


@pytest.mark.slow
def test_a_variant_runs_beside_its_algorithm_in_its_own_folders_with_its_own_settings(tmp_path):
    # The two runs share algorithm, env and seed: only the variant's folder keeps rl-zoo3 from writing both into
    # one run directory, and only its -params group makes it the joint update.
    joint_args = (*TINY[:PARAMS_END], "dsr_kwargs:dict(preset='paper', encoder_update='joint')", *TINY[PARAMS_END:])
    base = RunSpec("drq_dsr", ENV_ID, seed=6, n_timesteps=150, save_freq=150, args=TINY)
    joint = RunSpec("drq_dsr", ENV_ID, seed=6, n_timesteps=150, save_freq=150, args=joint_args, variant="joint")
    root, results = tmp_path / "logs", tmp_path / "results"
    outcomes = runner.run_grid([base, joint], root, jobs=1, results=results)
    assert [outcome.action for outcome in outcomes] == ["started", "started"], [o.error for o in outcomes]
    assert runner.run_dir(root, joint) != runner.run_dir(root, base)
    for spec, update in ((base, "separate"), (joint, "joint")):
        model = DrQDSR.load(runner.run_dir(root, spec) / f"{ENV_ID}.zip")
        assert model.dsr_config.encoder_update == update
        record = json.loads((results / spec.name / "runner.json").read_text())
        assert record["spec"] == spec.to_dict()
        assert ("variant" in record["spec"]) == (spec.variant is not None)
    assert (results / "drq_dsr-joint" / ENV_ID / "seed_6" / "evaluations.npz").is_file()
    rows = report.task_table(report.find_runs([results]))
    assert any(f"| {ENV_ID} | drq_dsr-joint | 1 |" in line for line in rows.splitlines())
    assert any(f"| {ENV_ID} | drq_dsr | 1 |" in line for line in rows.splitlines())
