"""rl-zoo3 integration: the start-up hook, the YAML, the experiment manager, the summary, the packaging.

The subprocess tests run the real commands a user types at a tiny budget on DistractingDMC-reacher-easy-v0
rendered by MuJoCo, two at a time (the machine has two cores): plain ``python -m rl_zoo3.train --algo
drq_dsr ...`` (no ``--gym-packages``, no ``--conf-file``: the start-up hook) beside our entry point
``python -m sb3_dsr.zoo train --algo drq ...`` (no hook needed, ends with the summary). ``make
test-zoo-oldest`` runs this file again under the oldest rl-zoo3 that setup.cfg allows.
"""

from __future__ import annotations

import argparse
import configparser
import inspect
import json
import re
import shlex
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml

import envs
from sb3_dsr import CURL, PAD, SVEA, DrQ, DrQDSR, DSRConfig, SequenceReplayBuffer, zoo
from sb3_dsr.zoo import hook
from sb3_dsr.zoo.experiment import DSRExperimentManager, Launch
from tests.subprocesses import TINY_DMC_ENV, TINY_NET, child_env, finish, start
from tests.toy_env import PixelPointMassEnv

th.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]
ENV_ID = "DistractingDMC-reacher-easy-v0"
N_STEPS = 300
EVAL_FREQ = 150
# Tiny but real: 48x48 frames without shadows, action repeat 8 (125-step episodes), small networks and batches.
TINY = [
    "--env-kwargs", *TINY_DMC_ENV,
    "-params", "batch_size:16", "buffer_size:1000", "learning_starts:100",
    TINY_NET,
    "--eval-freq", str(EVAL_FREQ), "--eval-episodes", "1", "--num-threads", "1",
]  # fmt: skip
HOOK_MISSING = (
    "The rl-zoo3 hook (sb3_dsr_zoo.pth) is not installed for {python}: after pip install -e . run "
    "python -m sb3_dsr.zoo install-hook (make install does), or pip install . (a wheel carries it)."
)


def run_dir(root: Path, algo: str) -> Path:
    return root / "logs" / algo / f"{ENV_ID}_1"


#: How each algorithm is trained by the fixture: plain rl-zoo3 (the hook) and our entry point (no hook needed).
ENTRY = {"drq_dsr": ("rl_zoo3.train",), "drq": ("sb3_dsr.zoo", "train")}


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """drq_dsr through ``python -m rl_zoo3.train`` and drq through ``python -m sb3_dsr.zoo train`` (whose
    summary ends the run), side by side; their outputs."""
    root = tmp_path_factory.mktemp("zoo")
    processes = {}
    for algo, (module, *command) in ENTRY.items():
        args = [*command, "--algo", algo, "--env", ENV_ID, "-n", str(N_STEPS), "--seed", "3", "-f", "logs", *TINY]
        processes[algo] = start(module, *args, cwd=root)
    # make train's time limit, reached before the first step: training stops at the first rollout end.
    limited = ["train", "--time-limit", "0.001", "--algo", "drq", "--env", ENV_ID, "-n", str(N_STEPS), "-f", "limited"]
    processes["limited"] = start("sb3_dsr.zoo", *limited, "--save-freq", "100", *TINY, cwd=root)
    return {"root": root, **{algo: finish(process) for algo, process in processes.items()}}


# ------------------------------------------------------------------------------------------------ the hook
def _site_modules(skip_pth: bool, **env: str) -> tuple[list[str], bool]:
    code = (
        "import json, site, sys\n"
        "before = set(sys.modules)\n"
        f"skip = {'sb3_dsr_zoo.pth' if skip_pth else ''!r}\n"
        "original = site.addpackage\n"
        "site.addpackage = lambda d, name, known: None if name == skip else original(d, name, known)\n"
        "site.main()\n"
        "finder = any(type(f).__name__ == 'RLZooFinder' for f in sys.meta_path)\n"
        "print(json.dumps([sorted(set(sys.modules) - before), finder]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-S", "-c", code], env=child_env(**env), capture_output=True, text=True, check=True
    )
    modules, finder = json.loads(out.stdout)
    return modules, finder


HOOK_MODULES = {"sb3_dsr", "sb3_dsr.zoo", "sb3_dsr.zoo.hook"}


def test_start_up_hook_imports_only_itself_and_the_standard_library_and_can_be_switched_off():
    with_hook, finder = _site_modules(skip_pth=False)
    assert finder, HOOK_MISSING.format(python=sys.executable)
    without_hook, finder_without = _site_modules(skip_pth=True)
    assert not finder_without
    added = set(with_hook) - set(without_hook)
    assert HOOK_MODULES <= added
    # Nothing heavy at interpreter start: only the hook, the lazy packages and standard-library modules.
    foreign = {m for m in added if m.split(".")[0] not in sys.stdlib_module_names} - HOOK_MODULES
    assert not foreign, f"the start-up hook imports {sorted(foreign)}"
    _, finder_off = _site_modules(skip_pth=False, SB3_DSR_ZOO_HOOK="0")
    assert not finder_off


def test_hook_adds_algorithms_and_envs_and_only_renames_the_experiment_manager():
    import rl_zoo3.exp_manager
    import rl_zoo3.utils

    assert hook.is_installed(), HOOK_MISSING.format(python=sys.executable)
    assert rl_zoo3.utils.ALGOS["drq"] is DrQ and rl_zoo3.utils.ALGOS["drq_dsr"] is DrQDSR
    assert rl_zoo3.utils.ALGOS["sac"].__name__ == "SAC"  # the built-in algorithms are untouched
    assert ENV_ID in gym.envs.registry and "DrivingDistracted-v0" in gym.envs.registry
    assert rl_zoo3.exp_manager.ExperimentManager is DSRExperimentManager
    # rl-zoo3's own class is our parent and keeps every one of its own methods.
    original = DSRExperimentManager.__mro__[1]
    assert (original.__module__, original.__name__) == ("rl_zoo3.exp_manager", "ExperimentManager")
    functions = [f for f in vars(original).values() if inspect.isfunction(f)]
    assert functions and all(f.__module__ == "rl_zoo3.exp_manager" for f in functions)
    # The wrapped loader still answers what tools ask a module's loader.
    assert inspect.getsource(rl_zoo3.utils).startswith("import")
    # Applying the patches again (install() after rl-zoo3 was imported) changes nothing.
    before = dict(rl_zoo3.utils.ALGOS)
    hook.install()
    assert rl_zoo3.utils.ALGOS == before and rl_zoo3.exp_manager.ExperimentManager is DSRExperimentManager


def test_every_algorithm_of_the_table_resolves_to_a_class_with_a_yaml_file():
    for name in zoo.ALGORITHMS:
        cls = zoo.algorithm_class(name)
        assert isinstance(cls, type) and hasattr(cls, "learn")
        assert zoo.hyperparams_file(name).is_file()
    with pytest.raises(ValueError, match="not an sb3-dsr algorithm"):
        zoo.algorithm_class("ppo")


def test_install_hook_writes_the_repository_pth_and_python_runs_it(tmp_path):
    assert (ROOT / hook.PTH_NAME).read_text() == hook.PTH_CONTENTS
    assert subprocess.run(
        [sys.executable, "-m", "sb3_dsr.zoo", "install-hook", "--site-packages", str(tmp_path)],
        env=child_env(), check=True, capture_output=True, text=True,
    ).stdout.strip() == f"wrote {tmp_path / hook.PTH_NAME}"  # fmt: skip
    assert (tmp_path / hook.PTH_NAME).read_text() == hook.PTH_CONTENTS
    # A fresh interpreter without site-packages' own .pth files gets the finder from the written file alone.
    code = (
        "import site, sys\n"
        f"site.addsitedir({str(tmp_path)!r})\n"
        "print(any(type(f).__name__ == 'RLZooFinder' for f in sys.meta_path))\n"
    )
    run = subprocess.run([sys.executable, "-S", "-c", code], env=child_env(), capture_output=True, text=True)
    assert run.stdout.strip() == "True", run.stderr
    assert hook.uninstall_pth(tmp_path) == str(tmp_path / hook.PTH_NAME) and not (tmp_path / hook.PTH_NAME).exists()
    assert hook.uninstall_pth(tmp_path) is None


def test_rl_zoo3_in_use_is_within_the_range_setup_cfg_allows_and_make_tests_its_floor():
    from importlib.metadata import version

    from packaging.requirements import Requirement

    config = configparser.ConfigParser()
    config.read(ROOT / "setup.cfg")
    zoo_extra = config["options.extras_require"]["zoo"]  # rl-zoo3 comes with the zoo extra, not the library
    requirements = [Requirement(line) for line in zoo_extra.split("\n") if line.strip()]
    (zoo_requirement,) = [r for r in requirements if r.name == "rl-zoo3"]
    assert zoo_requirement.specifier.contains(version("rl-zoo3")), f"rl-zoo3 {version('rl-zoo3')} is not allowed"
    floor = next(spec.version for spec in zoo_requirement.specifier if spec.operator == ">=")
    oldest = re.search(r"^ZOO_OLDEST \?= (\S+)$", (ROOT / "Makefile").read_text(), re.MULTILINE)
    assert oldest is not None and oldest.group(1).startswith(floor), "make test-zoo-oldest must test the floor"


# --------------------------------------------------------------------------------------------- hyperparams
def load_yaml(algo: str) -> dict:
    with open(zoo.hyperparams_file(algo)) as file:
        return yaml.safe_load(file)


def constructor_parameters(cls: type) -> set[str]:
    names: set[str] = set()
    for klass in cls.__mro__:
        if "__init__" in vars(klass):
            names |= set(inspect.signature(klass.__init__).parameters)
    return names


@pytest.mark.parametrize("algo, cls", [("drq", DrQ), ("drq_dsr", DrQDSR)])
def test_yaml_holds_table_a1_for_every_registered_task(algo, cls):
    entries = load_yaml(algo)
    registered = {env_id for env_id in gym.envs.registry if env_id.startswith("DistractingDMC-")}
    assert registered == {envs.dmc_env_id(d, t) for d, t in envs.DMC_TASKS}
    assert registered | {"DrivingDistracted-v0", "default"} == set(entries)
    rl_zoo_keys = {"n_timesteps", "policy", "env_kwargs", *zoo.YAML_EXTRAS}
    for env_id, entry in entries.items():
        unknown = set(entry) - constructor_parameters(cls) - rl_zoo_keys
        assert not unknown, f"{algo} {env_id}: {sorted(unknown)} are neither {cls.__name__} arguments nor rl-zoo3 keys"
        assert entry["learning_rate"] == 5e-4 and entry["gamma"] == 0.99 and entry["ent_coef"] == "auto_0.1"
        assert entry["buffer_size"] == 100_000 and entry["n_eval_episodes"] == 10
        assert eval(entry["policy_kwargs"])["features_dim"] == 50  # noqa: S307 (rl-zoo3 evaluates it the same way)
        if algo == "drq_dsr":
            config = DSRConfig.coerce(entry["dsr_kwargs"])
            assert (config.adaptive_c, config.seq_len, config.n_freqs) == (0.6, 3, 20)
        if env_id == "default":
            continue
        repeat = entry["env_kwargs"]["action_repeat"]
        if env_id == "DrivingDistracted-v0":
            assert entry["n_timesteps"] * repeat == 400_000 and entry["batch_size"] == 64
            assert (entry["env_kwargs"]["frame_height"], entry["env_kwargs"]["frame_width"]) == (84, 252)
            assert (entry["env_kwargs"]["distractions"], entry["eval_env_kwargs"]["distractions"]) == ("train", "test")
            assert entry["eval_metrics"] == "envs.driving:episode_metrics"
            continue
        domain, task = env_id.removeprefix("DistractingDMC-").removesuffix("-v0").rsplit("-", 1)
        assert repeat == envs.DMC_TASKS[(domain, task)]
        assert entry["n_timesteps"] * repeat == 500_000 and entry["eval_freq"] * repeat == 10_000
        assert entry["batch_size"] == 256
        assert (entry["env_kwargs"]["videos"], entry["eval_env_kwargs"]["videos"]) == ("train", "test")


@pytest.mark.parametrize("algo", ["curl", "pad", "svea"])
def test_yaml_covers_every_registered_task_with_the_references_settings(algo):
    """hyperparams/curl.yml, pad.yml and svea.yml: every registered task, only constructor arguments and rl-zoo3 /
    sb3_dsr.zoo keys (``eval_adaptation`` is PAD's evaluation switch for the zoo), the comparison's budget and
    evaluation, and each model builds from its entries."""
    cls = {"curl": CURL, "pad": PAD, "svea": SVEA}[algo]
    entries = load_yaml(algo)
    registered = {env_id for env_id in gym.envs.registry if env_id.startswith("DistractingDMC-")}
    assert registered | {"DrivingDistracted-v0", "default"} == set(entries)
    zoo_keys = {"n_timesteps", "policy", "env_kwargs", *zoo.YAML_EXTRAS, "eval_adaptation"}
    drq = load_yaml("drq")
    for env_id, entry in entries.items():
        unknown = set(entry) - constructor_parameters(cls) - zoo_keys
        assert not unknown, f"{algo} {env_id}: {sorted(unknown)}"
        assert (entry["encoder_tau"], entry["tau"], entry["ent_coef_lr"], entry["n_q_augs"]) == (0.05, 0.01, 1e-4, 1)
        for key in ("n_timesteps", "eval_freq", "n_eval_episodes", "env_kwargs", "eval_env_kwargs", "buffer_size"):
            assert entry.get(key) == drq[env_id].get(key), (env_id, key)  # the comparison's protocol
        expected_lr = 2e-4 if (algo, env_id) == ("curl", "DistractingDMC-cheetah-run-v0") else 1e-3
        assert entry["learning_rate"] == expected_lr
        assert entry["batch_size"] == (64 if env_id == "DrivingDistracted-v0" else 128)
    default = dict(entries["default"])
    kwargs = {k: v for k, v in default.items() if k not in zoo_keys}
    kwargs["policy_kwargs"] = eval(kwargs["policy_kwargs"])  # noqa: S307 (rl-zoo3 evaluates it the same way)
    model = cls(default["policy"], PixelPointMassEnv(size=24), **{**kwargs, "buffer_size": 100})
    assert model.policy.features_dim == (50 if algo == "curl" else 100)
    if algo == "pad":
        assert default["eval_adaptation"] is True and model.adapter().batch_size == 32
    if algo == "svea":  # DMC-GB's SVEA: alpha = beta = 0.5, the random convolution
        assert (model.svea_alpha, model.svea_beta, model.strong_augmentation) == (0.5, 0.5, "conv")


def manager(algo: str, tmp_path: Path, launch: Launch | None = None, **kwargs) -> DSRExperimentManager:
    cls = DSRExperimentManager if launch is None else DSRExperimentManager.with_launch(launch)
    return cls(argparse.Namespace(algo=algo), algo, ENV_ID, str(tmp_path), **kwargs)


def test_project_yaml_is_default_and_conf_file_overrides(tmp_path):
    ours = manager("drq_dsr", tmp_path)
    assert Path(ours.config) == zoo.hyperparams_file("drq_dsr")
    hyperparams, saved = ours.read_hyperparameters()
    assert hyperparams["batch_size"] == 256 and "eval_freq" not in hyperparams  # the extras are not model args
    assert (ours.eval_freq, ours.n_eval_episodes) == (2500, 10) and saved["eval_env_kwargs"] == {"videos": "test"}

    custom = tmp_path / "custom.yml"
    custom.write_text(yaml.safe_dump({ENV_ID: {"policy": "CnnPolicy", "n_timesteps": 10, "batch_size": 8}}))
    overridden = manager("drq_dsr", tmp_path, config=str(custom))
    assert overridden.config == str(custom)
    assert overridden.read_hyperparameters()[0]["batch_size"] == 8

    explicit = manager("drq", tmp_path, eval_freq=777, n_eval_episodes=2)  # as --eval-freq / --eval-episodes
    explicit.read_hyperparameters()
    assert (explicit.eval_freq, explicit.n_eval_episodes) == (777, 2)

    stock = manager("sac", tmp_path)  # other algorithms keep rl-zoo3's own files
    assert Path(stock.config).parent != zoo.hyperparams_dir() and stock.sb3_dsr is None


def test_command_line_eval_flags_win_over_the_yaml_only_when_typed(tmp_path):
    # rl-zoo3's train() always passes eval_freq=25000 (its command-line default): the command line decides.
    typed = Launch(argv=("--algo", "drq", "--eval-freq", "25000", "--eval-episodes=5"))
    as_typed = manager("drq", tmp_path, launch=typed, eval_freq=25000, n_eval_episodes=5)
    as_typed.read_hyperparameters()
    assert (as_typed.eval_freq, as_typed.n_eval_episodes) == (25000, 5)
    untyped = manager("drq", tmp_path, launch=Launch(argv=("--algo", "drq")), eval_freq=25000, n_eval_episodes=5)
    untyped.read_hyperparameters()
    assert (untyped.eval_freq, untyped.n_eval_episodes) == (2500, 10)  # the YAML's
    # The hook's path: the process's command line counts only when it is this run's train command.
    assert Launch.from_command_line(argparse.Namespace(algo="drq"), "drq", ["-m", "pytest"]) == Launch()
    assert Launch.from_command_line(argparse.Namespace(algo="drq"), "drq", ["--algo=drq"]).argv == ("--algo=drq",)


# ------------------------------------------------------------------------------------- train/enjoy/video
@pytest.mark.slow
def test_both_entry_points_train_with_the_project_yaml_and_write_logs_config_and_evaluations(trained):
    root = trained["root"]
    for algo in ("drq_dsr", "drq"):
        directory = run_dir(root, algo)
        output = trained[algo]
        assert f"Loading hyperparameters from: {zoo.hyperparams_file(algo)}" in output
        assert f"Saving to logs/{algo}/{ENV_ID}_1" in output
        with np.load(directory / "evaluations.npz") as evaluations:
            assert list(evaluations["timesteps"]) == list(range(EVAL_FREQ, N_STEPS + 1, EVAL_FREQ))
            assert evaluations["results"].shape == (N_STEPS // EVAL_FREQ, 1)
            assert np.all(evaluations["ep_lengths"] == 1000 // 8)  # whole 1000-physics-step episodes
        config = yaml.load((directory / ENV_ID / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
        assert config["batch_size"] == 16 and config["learning_rate"] == 5e-4 and config["ent_coef"] == "auto_0.1"
        assert ("dsr_kwargs" in config) == (algo == "drq_dsr")
        args = yaml.load((directory / ENV_ID / "args.yml").read_text(), Loader=yaml.UnsafeLoader)
        assert (args["algo"], args["env"], args["seed"]) == (algo, ENV_ID, 3)
        run = json.loads((directory / zoo.RUN_FILE).read_text())
        module, *command = ENTRY[algo]
        assert run["argv"][0] == "--algo" and run["summary"] == (module == "sb3_dsr.zoo")
        assert run["env_kwargs"] == {"action_repeat": 8, "size": 48, "shadows": False}
        assert run["eval_env_kwargs"] == {"action_repeat": 8, "size": 48, "shadows": False, "videos": "test"}  # unseen
        monitor = (directory / "0.monitor.csv").read_text().splitlines()
        assert len(monitor) == 2 + N_STEPS // 125  # two header lines, then one row per finished episode
        with zipfile.ZipFile(directory / f"{ENV_ID}.zip") as archive:
            assert json.loads(archive.read("data"))["num_timesteps"] == N_STEPS


@pytest.mark.slow
def test_loading_for_inference_reserves_no_replay_memory(trained):
    import rl_zoo3.utils

    model_zip = run_dir(trained["root"], "drq_dsr") / f"{ENV_ID}.zip"
    model = rl_zoo3.utils.ALGOS["drq_dsr"].load(model_zip, buffer_size=100_000, device="cpu")
    assert isinstance(model.replay_buffer, SequenceReplayBuffer)
    assert model.replay_buffer.nbytes == 0
    projected = SequenceReplayBuffer.projected_nbytes(100_000, model.observation_space, model.action_space)
    assert projected > 200 * 2**20  # what an eager buffer of the YAML's size would have taken


@pytest.mark.slow
def test_summary_reports_the_last_evaluation_and_writes_curve_video_and_replay_commands(trained):
    import imageio.v3 as iio
    import matplotlib.image

    root, output = trained["root"], trained["drq"]
    directory = run_dir(root, "drq")
    assert "sb3-dsr: run finished" in output and "sb3-dsr: run finished" not in trained["drq_dsr"]
    with np.load(directory / "evaluations.npz") as evaluations:
        last = evaluations["results"][-1]
    assert f"last evaluation (step {N_STEPS}): {last.mean():.1f} ± {last.std():.1f}" in output
    assert "evaluation env (videos='test')" in output  # what differs from the training env
    assert f"agent steps ({N_STEPS * 8:,} frames), " in output and ", 1 torch thread\n" in output  # --num-threads 1
    assert (directory / "summary.txt").read_text().strip() in output
    image = matplotlib.image.imread(directory / "learning_curve.png")
    assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 300
    frames = iio.imread(directory / "agent.gif", index=None)
    assert frames.shape[0] == 101 and frames.shape[1:3] == (256, 256)  # reset + 100 steps, not the 48-px frames
    assert frames.std() > 5  # a picture, not a blank frame
    commands = [line.strip() for line in output.splitlines() if line.strip().startswith("python -m rl_zoo3.")]
    assert len(commands) == 2 and all("videos:'test'" in command for command in commands)
    assert f"-n {1000 // 8}" in commands[0]  # one whole episode


@pytest.mark.slow
def test_enjoy_and_the_printed_record_video_command_replay_the_trained_agents(trained):
    root = trained["root"]
    common = ["--env", ENV_ID, "-f", "logs", "--exp-id", "1"]
    enjoy = start("rl_zoo3.enjoy", "--algo", "drq_dsr", *common, "--no-render", "-n", "130", cwd=root)
    record = next(line.strip() for line in trained["drq"].splitlines() if "rl_zoo3.record_video" in line)
    module, *args = shlex.split(record)[2:]  # python -m MODULE ARGS, as a user pastes it
    args[args.index("-n") + 1] = "20"  # a short video
    video = start(module, *args, cwd=root)
    enjoy_output, _ = finish(enjoy), finish(video)
    assert "Mean episode length: 125.00" in enjoy_output
    videos = list((run_dir(root, "drq") / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
    import av

    with av.open(str(videos[0])) as container:  # the 48-pixel agent at a size a person can watch
        stream = container.streams.video[0]
        assert (stream.width, stream.height) == (256, 256)


def test_resume_of_a_finished_run_says_it_is_complete_and_changes_nothing(trained, capsys):
    from sb3_dsr.zoo.cli import main

    directory = run_dir(trained["root"], "drq")
    before = {path: path.stat().st_mtime_ns for path in directory.rglob("*")}
    assert main(["resume", str(directory)]) == 0
    printed = capsys.readouterr().out
    assert f"is complete ({N_STEPS} of {N_STEPS} steps)" in printed and "nothing changed" in printed
    assert f"python -m sb3_dsr.zoo summary {directory}" in printed
    assert {path: path.stat().st_mtime_ns for path in directory.rglob("*")} == before  # no file written


def test_time_limit_stops_training_after_a_checkpoint_and_the_summary_says_how_to_finish(trained):
    from sb3_dsr.zoo.callbacks import latest_checkpoint

    directory = trained["root"] / "limited" / "drq" / f"{ENV_ID}_1"
    output = trained["limited"]
    assert "sb3-dsr: the time limit (0.001 min) has passed at 1 step: checkpoint saved, training stops" in output
    checkpoint = latest_checkpoint(directory)  # what resume continues from, whole
    assert checkpoint is not None and checkpoint.num_timesteps == 1 and not checkpoint.missing_files()
    with zipfile.ZipFile(directory / f"{ENV_ID}.zip") as archive:  # saved as after a finished run, which SB3
        assert json.loads(archive.read("data"))["num_timesteps"] == 2  # ends in the step after the checkpoint
    assert "2 agent steps (16 frames)" in output and f"(stopped early: {N_STEPS} were planned)" in output
    assert f"to train all {N_STEPS} steps: python -m sb3_dsr.zoo resume limited/drq/{ENV_ID}_1 (from its " in output
    assert "checkpoint at 1 steps)" in output
    assert "no evaluation was run before training stopped" in output
    run = json.loads((directory / zoo.RUN_FILE).read_text())
    assert "--time-limit" not in run["argv"]  # resume trains to the planned total


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_train_stops_at_its_time_limit_unless_it_is_emptied():
    def command(*variables: str) -> str:
        # -o: the install stamp counts as up to date, so that nothing is installed (a stamp that names a makefile
        # would be remade even under -n, reinstalling the venv in the middle of the suite).
        stamp = ".venv/.installed-stamp"
        made = subprocess.run(["make", "-n", "train", f"STAMP={stamp}", "-o", stamp, "THREADS=1", *variables],
                              cwd=ROOT, capture_output=True, text=True, check=True)  # fmt: skip
        return made.stdout

    assert "--time-limit 9 " in command() and "--save-freq 1000" in command()  # a checkpoint to resume from
    assert "--time-limit" not in command("TIME_LIMIT=")


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["0"], "give the minutes as a positive number"),
        (["-3"], "give the minutes as a positive number"),
        (["nine"], "give the minutes as a positive number"),
        ([], "needs the minutes after it"),
        (["9", "-optimize"], "bound -optimize with --n-trials and --n-timesteps instead"),
    ],
)
def test_time_limit_refuses_what_is_not_a_positive_number_of_minutes_of_training(args, expected, capsys):
    from sb3_dsr.zoo.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["train", "--time-limit", *args])
    assert stop.value.code == 2 and expected in capsys.readouterr().err


@pytest.mark.slow
def test_curl_and_pad_train_through_rl_zoo3_and_pad_evaluates_and_replays_with_adaptation(tmp_path):
    """``--algo curl`` and ``--algo pad`` as typed; PAD's evaluations during training and ``rl_zoo3.enjoy`` adapt
    (the protocol of the paper's PAD row) and say so."""
    processes = {
        algo: start(
            "rl_zoo3.train",
            "--algo",
            algo,
            "--env",
            ENV_ID,
            "-n",
            "200",
            "--seed",
            "1",
            "-f",
            "logs",
            *TINY,
            cwd=tmp_path,
        )  # fmt: skip
        for algo in ("curl", "pad")
    }
    outputs = {algo: finish(process) for algo, process in processes.items()}
    for algo in ("curl", "pad"):
        with np.load(run_dir(tmp_path, algo) / "evaluations.npz") as logged:
            assert list(logged["timesteps"]) == [EVAL_FREQ]
    assert "evaluations adapt the encoder" in outputs["pad"] and "evaluations adapt" not in outputs["curl"]
    model = run_dir(tmp_path, "pad") / f"{ENV_ID}.zip"
    common = ["--env", ENV_ID, "-f", "logs", "--exp-id", "1", "--no-render", "-n", "40", "--load-last-checkpoint"]
    enjoy = finish(start("rl_zoo3.enjoy", "--algo", "pad", *common[:-1], cwd=tmp_path))
    assert "policy adaptation during deployment" in enjoy and model.is_file()


def test_eval_callback_records_episode_metrics_atomically_and_round_trips(tmp_path):
    from stable_baselines3.common.env_util import make_vec_env

    from envs.driving import episode_metrics
    from sb3_dsr.zoo.callbacks import AtomicEvalCallback

    kwargs = dict(frame_height=32, frame_width=96, max_episode_steps=12)
    train_env = make_vec_env("DrivingDistracted-v0", env_kwargs=kwargs, seed=0)
    eval_env = make_vec_env("DrivingDistracted-v0", env_kwargs={**kwargs, "distractions": "test"}, seed=1)

    def callback(log_path: Path) -> AtomicEvalCallback:
        return AtomicEvalCallback(
            eval_env, n_eval_episodes=2, eval_freq=10, log_path=str(log_path), metrics_fn=episode_metrics, verbose=0
        )

    evaluation = callback(tmp_path)
    model = DrQ(
        "CnnPolicy", train_env, buffer_size=200, batch_size=8, learning_starts=10, policy_kwargs=dict(net_arch=[16])
    )
    model.learn(20, callback=evaluation)
    with np.load(tmp_path / "evaluations.npz") as logged:
        assert list(logged["timesteps"]) == [10, 20]
        # The metrics belong to the very episodes whose returns and lengths rl-zoo3 logs.
        np.testing.assert_array_equal(logged["metric_steps"], logged["ep_lengths"])
        np.testing.assert_allclose(logged["metric_reward"], logged["results"], atol=1e-4)
        assert logged["metric_distance"].shape == (2, 2)
        saved = {key: logged[key].copy() for key in logged.files}
    assert not [p.name for p in tmp_path.iterdir() if ".tmp-" in p.name]  # atomic writes leave nothing behind
    state = json.loads(json.dumps(evaluation.state_dict()))  # plain JSON
    restored = callback(tmp_path / "restored")
    restored.load_state_dict(state)
    assert restored.best_mean_reward == evaluation.best_mean_reward
    with np.load(tmp_path / "restored" / "evaluations.npz") as logged:
        assert sorted(logged.files) == sorted(saved)
        for key, value in saved.items():
            np.testing.assert_allclose(logged[key], value)


# ---------------------------------------------------------------------------------------------- packaging
def test_regular_wheel_carries_the_hook_and_the_yaml_and_editable_wheel_builds_cleanly(tmp_path):
    source = tmp_path / "src"
    ignore = (".venv*", ".git", "logs", "results", "reports", "*.egg-info", "build", "dist", "__pycache__", ".cache")
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(*ignore))
    wheels, logs = {}, {}
    for kind in ("wheel", "editable"):  # what pip install . / pip install -e . build (one process each)
        out = tmp_path / kind
        out.mkdir()
        build = f"from setuptools import build_meta as b; import sys; print(b.build_{kind}(sys.argv[1]))"
        done = subprocess.run([sys.executable, "-c", build, str(out)], cwd=source, check=True, capture_output=True)
        logs[kind] = done.stdout.decode() + done.stderr.decode()
        (wheel,) = out.glob("*.whl")
        with zipfile.ZipFile(wheel) as archive:
            wheels[kind] = {name: archive.read(name) for name in archive.namelist() if not name.endswith("/")}
    regular = wheels["wheel"]
    assert regular[hook.PTH_NAME].decode() == hook.PTH_CONTENTS  # at the root: site-packages runs it
    for algo in zoo.ALGORITHMS:
        assert regular[f"sb3_dsr/hyperparams/{algo}.yml"] == (ROOT / "hyperparams" / f"{algo}.yml").read_bytes()
    # setuptools would warn here if the build_py customisation broke editable builds.
    assert "Customization incompatible with editable install" not in logs["editable"]
    assert not any(name.endswith(".yml") for name in wheels["editable"])  # read from the checkout instead
