"""``python -m sb3_dsr.zoo``: rl-zoo3's commands with sb3-dsr's algorithms, resume, summary and the hook.

    python -m sb3_dsr.zoo train [--no-summary] [--time-limit MIN] ARGS  # = python -m rl_zoo3.train ARGS, then
                                                                        #   the summary
    python -m sb3_dsr.zoo enjoy ARGS                     # = python -m rl_zoo3.enjoy ARGS
    python -m sb3_dsr.zoo record_video ARGS              # = python -m rl_zoo3.record_video ARGS
    python -m sb3_dsr.zoo resume RUN_DIR [--time-limit MIN] [ARGS]  # continue a run from its last checkpoint
    python -m sb3_dsr.zoo summary RUN_DIR                # evaluation, learning curve, video of a finished run
    python -m sb3_dsr.zoo status                         # is the start-up hook installed? which rl-zoo3?
    python -m sb3_dsr.zoo install-hook                   # write sb3_dsr_zoo.pth (editable installs need it)
    python -m sb3_dsr.zoo uninstall-hook

``ARGS`` are rl-zoo3's own arguments. ``--time-limit MIN`` stops training once MIN minutes have passed since
the command started, after a checkpoint (with ``--save-freq``): ``resume`` finishes the run later. These commands
need no start-up hook: they register the algorithms and environments themselves
(:func:`sb3_dsr.zoo.experiment.run_rl_zoo3`).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["main"]

COMMANDS = ("train", "enjoy", "record_video", "resume", "summary", "status", "install-hook", "uninstall-hook")
NO_SUMMARY = "--no-summary"
TIME_LIMIT = "--time-limit"


def _pop_time_limit(rest: Sequence[str]) -> tuple[list[str], float | None]:
    """``rest`` without ``--time-limit MIN`` (or ``--time-limit=MIN``), and the limit in seconds (None: none)."""
    rest, value = list(rest), None
    for index, arg in enumerate(rest):
        if arg == TIME_LIMIT or arg.startswith(TIME_LIMIT + "="):
            if "=" in arg:
                value, del_count = arg.split("=", 1)[1], 1
            elif index + 1 < len(rest):
                value, del_count = rest[index + 1], 2
            else:
                raise ValueError(f"{TIME_LIMIT} needs the minutes after it, e.g. {TIME_LIMIT} 9")
            del rest[index : index + del_count]
            break
    if value is None:
        return rest, None
    try:
        minutes = float(value)
    except ValueError:
        minutes = math.nan
    if not (math.isfinite(minutes) and minutes > 0):
        raise ValueError(f"{TIME_LIMIT} {value}: give the minutes as a positive number (e.g. {TIME_LIMIT} 9)")
    return rest, 60.0 * minutes


def _status() -> int:
    import importlib.metadata
    import site

    from sb3_dsr.zoo import hook
    from sb3_dsr.zoo.registration import ALGORITHMS, hyperparams_dir

    directories = [*site.getsitepackages(), site.getusersitepackages()]
    pth_files = [str(Path(d) / hook.PTH_NAME) for d in directories if (Path(d) / hook.PTH_NAME).is_file()]
    print(f"start-up hook on sys.meta_path: {hook.is_installed()}")
    print(f"{hook.PTH_NAME}: {', '.join(pth_files) or 'not found in ' + ', '.join(directories)}")
    if not pth_files:
        print("  (an editable install cannot carry it: run python -m sb3_dsr.zoo install-hook)")
    try:
        print(f"rl-zoo3: {importlib.metadata.version('rl-zoo3')}")
    except importlib.metadata.PackageNotFoundError:
        print('rl-zoo3: not installed (sb3-dsr\'s zoo extra: pip install "sb3-dsr[zoo]")')
    try:
        print(f"hyperparameters: {hyperparams_dir()}")
    except FileNotFoundError as error:
        print(f"hyperparameters: {error}")
    print(f"algorithms: {', '.join(sorted(ALGORITHMS))}")
    return 0 if hook.is_installed() and pth_files else 1


def _site_packages_option(name: str, rest: Sequence[str]) -> str | None:
    parser = argparse.ArgumentParser(prog=f"python -m sb3_dsr.zoo {name}")
    parser.add_argument("--site-packages", default=None, help="the folder (default: this interpreter's site-packages)")
    return parser.parse_args(list(rest)).site_packages


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command of ``python -m sb3_dsr.zoo`` (see the module documentation); return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="python -m sb3_dsr.zoo",
        description="rl-zoo3 with sb3-dsr's algorithms. 'train', 'enjoy' and 'record_video' take rl-zoo3's own "
        "arguments and work without the start-up hook ('train' ends with a summary unless --no-summary; "
        "--time-limit MIN stops its training after MIN minutes, after a checkpoint); "
        "'resume RUN_DIR' continues a killed run; 'summary RUN_DIR' summarises a finished one; 'status' says "
        "whether the hook is installed; 'install-hook' installs it (needed after pip install -e .).",
    )
    parser.add_argument("command", choices=COMMANDS)
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        parser.parse_args(argv[:1])  # prints the usage error and exits
    from sb3_dsr.zoo import hook

    if command == "status":
        return _status()
    if command in ("install-hook", "uninstall-hook"):
        directory = _site_packages_option(command, rest)
        if command == "install-hook":
            print(f"wrote {hook.install_pth(directory)}")
        else:
            removed = hook.uninstall_pth(directory)
            print(f"removed {removed}" if removed else f"no {hook.PTH_NAME} there")
        return 0
    from sb3_dsr.extras import MissingExtraError, require_extra

    try:
        require_extra("zoo", f"python -m sb3_dsr.zoo {command}")
    except MissingExtraError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    from sb3_dsr.zoo.experiment import Launch, resume, run_rl_zoo3
    from sb3_dsr.zoo.runs import ResumeError

    time_limit_s = None
    if command in ("train", "resume"):
        try:
            rest, time_limit_s = _pop_time_limit(rest)
        except ValueError as error:
            parser.error(str(error))
        if time_limit_s is not None and {"-optimize", "--optimize-hyperparameters"} & set(rest):
            parser.error(f"{TIME_LIMIT} stops a training run, not a hyperparameter search: bound -optimize with "
                         "--n-trials and --n-timesteps instead")  # fmt: skip
    if command in ("resume", "summary"):
        if not rest or rest[0].startswith("-"):
            parser.error(f"{command} needs the run directory: python -m sb3_dsr.zoo {command} RUN_DIR")
        try:
            if command == "resume":
                resume(rest[0], rest[1:], time_limit_s=time_limit_s)
            else:
                from sb3_dsr.zoo.summary import summarize_run

                summarize_run(rest[0])
        except ResumeError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        return 0
    if command == "train":
        summary = NO_SUMMARY not in rest
        rest = [arg for arg in rest if arg != NO_SUMMARY]
        run_rl_zoo3(command, rest, Launch(argv=tuple(rest), summary=summary, time_limit_s=time_limit_s))
        return 0
    run_rl_zoo3(command, rest)
    return 0
