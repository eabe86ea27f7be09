"""The experiment grids of the paper's tables, as lists of :class:`RunSpec` for :mod:`sb3_dsr.experiments.runner`.

======== ================================================================ ==========================
grid     runs                                                             budget per run
======== ================================================================ ==========================
dmc      Table 1: 6 DistractingDMC tasks x 3 seeds x {drq, drq_dsr, curl, pad}   500K frames (the YAML's)
driving  Table 2: DrivingDistracted-v0 x 3 seeds x {drq, drq_dsr, curl, pad}     400K frames (the YAML's)
mini     CPU-sized Table 1: {reacher-easy, walker-stand} x 3 seeds x {drq, drq_dsr}   50K frames, 64x64 frames,
                                                                          batch 32 (about 2 h, 2 cores)
smoke    reacher-easy x 2 seeds x {drq, drq_dsr}, as mini               12K frames (~30 min, 1 core)
dmcgb    DMC-GB's protocol: walker-walk x 3 seeds x {drq, svea, drq_dsr},   2M frames (500K agent steps,
         trained on the clean scene, evaluated clean, color_hard, video_hard  action repeat 4)
gen      the pre-registered generalisation grid (results/gen/PROTOCOL.md): 50K frames (25K agent steps),
         walker-walk x 5 seeds x {drq, drq_dsr}; a DrQ finger-spin pilot, and   64x64, batch 32, bf16,
         finger-spin x 3 seeds x {drq, drq_dsr} if the pilot learns             four evaluation conditions
update_order  reacher-easy x 3 seeds x {drq, drq_dsr, drq_dsr-joint}: does the   12K frames (3K agent steps),
         encoder update order move DrQDSR's latent with the video?             64x64, batch 32
dmc_terms  reacher-easy x 3 seeds x drq_dsr-no_forward (use_forward=False),    as update_order
         against update_order's drq and drq_dsr runs
======== ================================================================ ==========================

Every run uses the project's hyperparameters (``hyperparams/<algo>.yml``, the paper's Table A1);
a grid only adds a checkpoint interval and, for the CPU-sized grids, overrides that say what they shrink.
More algorithms join the paper's grids (dmc, driving) by being added to :data:`ALGOS` once they have a YAML
file; :data:`ALGOS` holds the paper's baselines only (SVEA, which is not one, is in the dmcgb grid).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = [
    "ALGOS",
    "REPORT_REFERENCES",
    "report_inputs",
    "DMCGB_ALGOS",
    "DMCGB_EVAL_ARGS",
    "DMCGB_EVAL_CONDITIONS",
    "DMC_ACTION_REPEAT",
    "GRIDS",
    "GRID_PRECISION",
    "RunSpec",
    "TABLE1_TASKS",
    "finger_spin_pilot",
    "grid",
    "select",
]

#: The algorithms compared (the paper's CURL and PAD join when they exist).
ALGOS = ("drq", "drq_dsr", "curl", "pad")
#: The six tasks of the paper's Table 1, with their action repeat (as :data:`envs.DMC_TASKS`).
TABLE1_TASKS = ("reacher-easy", "finger-spin", "pendulum-swingup", "hopper-stand", "walker-walk", "walker-stand")
DMC_ACTION_REPEAT = {
    "reacher-easy": 4,
    "finger-spin": 2,
    "pendulum-swingup": 4,
    "hopper-stand": 4,
    "walker-walk": 2,
    "walker-stand": 4,
}
SEEDS = (0, 1, 2)
#: Between an algorithm and a variant's name in a run's label (``drq_dsr-joint``); rl-zoo3's names have none.
VARIANT_SEPARATOR = "-"


@dataclass(frozen=True)
class RunSpec:
    """One rl-zoo3 training run.

    :param algo: rl-zoo3 algorithm name (``drq``, ``drq_dsr``)
    :param env: Gymnasium ID
    :param seed: random seed
    :param n_timesteps: agent steps (``None``: the YAML's ``n_timesteps``)
    :param save_freq: agent steps between resumable checkpoints
    :param args: further ``rl_zoo3.train`` arguments, e.g. ``("-params", "batch_size:32")``
    :param variant: a named variant of ``algo`` that ``args`` configure (``"joint"``: DrQDSR's joint encoder
        update), so that two runs of one algorithm, env and seed can share a grid; ``None``: the algorithm's own
    """

    algo: str
    env: str
    seed: int
    n_timesteps: int | None = None
    save_freq: int = 10_000
    args: tuple[str, ...] = field(default_factory=tuple)
    variant: str | None = None

    @property
    def label(self) -> str:
        """What tables and plots call the run's algorithm: ``<algo>`` or ``<algo>-<variant>``."""
        return self.algo if self.variant is None else f"{self.algo}{VARIANT_SEPARATOR}{self.variant}"

    @property
    def name(self) -> str:
        """``<label>/<env>/seed_<seed>``: the run's name, and its folder under ``results/<grid>/``."""
        return f"{self.label}/{self.env}/seed_{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        """The specification as JSON values (what ``runner.json`` records, to tell runs apart); ``variant`` only
        where one is set, so the records of runs without one read as they always have."""
        payload = asdict(self)
        payload["args"] = list(self.args)
        if self.variant is None:
            del payload["variant"]
        return payload


def dmc_env(task: str) -> str:
    """The Gymnasium ID of a DistractingDMC task named ``<domain>-<task>``."""
    return f"DistractingDMC-{task}-v0"


def _dmc(tasks: tuple[str, ...], seeds: tuple[int, ...], frames_per_checkpoint: int = 50_000) -> list[RunSpec]:
    return [
        RunSpec(algo, dmc_env(task), seed, save_freq=frames_per_checkpoint // DMC_ACTION_REPEAT[task])
        for task in tasks
        for seed in seeds
        for algo in ALGOS
    ]


def dmc_grid() -> list[RunSpec]:
    """Table 1: 6 tasks x 3 seeds x {drq, drq_dsr, curl, pad}, 500K frames, eval every 10K frames on unseen videos."""
    return _dmc(TABLE1_TASKS, SEEDS)


def driving_grid() -> list[RunSpec]:
    """Table 2: DrivingDistracted-v0, 3 seeds x {drq, drq_dsr, curl, pad}, 400K frames."""
    return [RunSpec(algo, "DrivingDistracted-v0", seed, save_freq=50_000) for seed in SEEDS for algo in ALGOS]


#: What ``mini`` changes from Table A1 to fit about an hour per run on one CPU core (docs/grids.md).
MINI_OVERRIDES = (
    "--env-kwargs", "action_repeat:4", "size:64", "distraction:'hard'", "protocol:'paper'", "videos:'train'",
    "-params", "batch_size:32",
)  # fmt: skip
MINI_FRAMES = 50_000
#: reacher-easy (the paper's first task) and walker-stand: of the paper's six tasks the one that learns most per
#: CPU hour (action repeat 4, so 12.5K updates for 50K frames; dense reward; DrQ reaches most of its final return
#: within the first 100K frames on the clean suite), with a 6-dim action for the inverse-dynamics term.
MINI_TASKS = ("reacher-easy", "walker-stand")


def mini_grid() -> list[RunSpec]:
    """reacher-easy and walker-stand, 3 seeds x {drq, drq_dsr}, 50K frames (12.5K agent steps) at 64x64 and batch 32.

    Everything else is Table A1 (lr, temperature, replay, networks, DSR's c and T, K=M=2); the evaluation
    is the paper's: every 10K frames, 10 episodes, the unseen test videos (at 64x64 too). DrQDSR runs are
    listed first so that the longest runs start first when two run side by side.
    """
    runs = []
    for task in MINI_TASKS:
        steps = MINI_FRAMES // DMC_ACTION_REPEAT[task]
        runs += [
            RunSpec(algo, dmc_env(task), seed, n_timesteps=steps, save_freq=2_500, args=MINI_OVERRIDES)
            for algo in ("drq_dsr", "drq")
            for seed in SEEDS
        ]
    return runs


SMOKE_OVERRIDES = (
    "--env-kwargs", "action_repeat:4", "size:64", "distraction:'hard'", "protocol:'paper'", "videos:'train'",
    "-params", "batch_size:32",
    "--eval-freq", "500", "--eval-episodes", "5",
)  # fmt: skip


def smoke_grid() -> list[RunSpec]:
    """About half an hour on one core: reacher-easy, 2 seeds x {drq, drq_dsr}, 12K frames (3K agent steps),
    evaluated every 2K frames (5 episodes); the mini grid's settings otherwise. Shows the pipeline end to
    end (``make bench-smoke && make report GRID=smoke``), not which algorithm is better."""
    return [
        RunSpec(algo, dmc_env("reacher-easy"), seed, n_timesteps=3_000, save_freq=1_000, args=SMOKE_OVERRIDES)
        for algo in ("drq_dsr", "drq")
        for seed in (0, 1)
    ]


#: The update-order comparison (docs/algorithms.md): the smoke grid's settings, evaluated every 4K frames.
UPDATE_ORDER_OVERRIDES = (*SMOKE_OVERRIDES[:6], "--eval-freq", "1000", "--eval-episodes", "5")
#: Each variant's one ``-params`` group (rl-zoo3 keeps only the last one given): "separate" is the paper preset.
#: fp32 on every run, so that the runs compare on any machine.
UPDATE_ORDER_POLICY_KWARGS = "dict(net_arch=[1024, 1024], features_dim=50, encoder_kwargs=dict(precision='fp32'))"
_UPDATE_ORDER_SHARED_PARAMS = ("-params", "batch_size:32", f"policy_kwargs:{UPDATE_ORDER_POLICY_KWARGS}")
UPDATE_ORDER_PARAMS = {
    None: _UPDATE_ORDER_SHARED_PARAMS,
    "joint": (*_UPDATE_ORDER_SHARED_PARAMS, "dsr_kwargs:dict(preset='paper', encoder_update='joint')"),
    "no_forward": (*_UPDATE_ORDER_SHARED_PARAMS, "dsr_kwargs:dict(preset='paper', use_forward=False)"),
}


def update_order_grid() -> list[RunSpec]:
    """Whether DrQDSR's encoder update order moves its latent with the video: reacher-easy, seeds 0-2, DrQ,
    DrQDSR "paper" (``encoder_update="separate"``, Algorithm 1) and DrQDSR with the joint update (variant
    ``joint``), 12K frames (3K agent steps) at 64x64 and batch 32; each final model's state-matched shift and
    retrieval come from the runner's evidence step (``make report GRID=update_order``)."""
    runs = []
    for seed in SEEDS:
        for algo, variant in (("drq_dsr", None), ("drq_dsr", "joint"), ("drq", None)):
            params = UPDATE_ORDER_PARAMS[variant]
            runs.append(
                RunSpec(
                    algo,
                    dmc_env("reacher-easy"),
                    seed,
                    n_timesteps=3_000,
                    save_freq=1_000,
                    args=(*UPDATE_ORDER_OVERRIDES, *params),
                    variant=variant,
                )
            )
    return runs


def dmc_terms_grid() -> list[RunSpec]:
    """The toy_terms grid's passing ablation on DistractingDMC (results/dmc_terms/PROTOCOL.md): DrQDSR "paper"
    with ``use_forward=False`` (variant ``no_forward``), reacher-easy, seeds 0-2, at the update_order grid's
    settings exactly, so that grid's DrQ and "paper" runs are its references."""
    return [
        RunSpec(
            "drq_dsr",
            dmc_env("reacher-easy"),
            seed,
            n_timesteps=3_000,
            save_freq=1_000,
            args=(*UPDATE_ORDER_OVERRIDES, *UPDATE_ORDER_PARAMS["no_forward"]),
            variant="no_forward",
        )
        for seed in SEEDS
    ]


#: Grids whose report compares their runs with another grid's (identical settings, named in their protocol).
REPORT_REFERENCES: dict[str, tuple[str, ...]] = {"dmc_terms": ("update_order",)}


def report_inputs(name: str, root: str = "results") -> list[str]:
    """The results folders of grid ``name``'s report: its own, then those of its reference grids."""
    return [f"{root}/{grid_name}" for grid_name in (name, *REPORT_REFERENCES.get(name, ()))]


#: The DMControl Generalization Benchmark comparison (issue 26): the backbone, DMC-GB's strong baseline and DSR.
DMCGB_ALGOS = ("drq", "svea", "drq_dsr")
#: Of DMC-GB's five tasks, the one it trains by default.
DMCGB_TASKS = ("walker-walk",)
#: DMC-GB's action repeat (its default for every task, walker-walk included; ours is 2 for walker-walk).
DMCGB_ACTION_REPEAT = 4
#: DMC-GB's budget: its train loop's "500k" steps, each an agent step of ``DMCGB_ACTION_REPEAT`` frames.
DMCGB_AGENT_STEPS = 500_000
#: DMC-GB trains on the clean scene (no distraction), at its action repeat, and evaluates every 10K agent steps.
DMCGB_TRAIN_OVERRIDES = (
    "--env-kwargs", f"action_repeat:{DMCGB_ACTION_REPEAT}", "distraction:None",
    "--eval-freq", "10000",
)  # fmt: skip
#: The conditions a dmcgb run is evaluated under: name -> env kwargs layered over the training env's
#: (``protocol`` is the DMC-GB test mode of envs/dmc.py).
DMCGB_EVAL_CONDITIONS: dict[str, dict[str, Any]] = {
    "clean": {},
    "color_hard": {"protocol": "color_hard"},
    "video_hard": {"protocol": "video_hard"},
}
#: The rl_zoo3.train arguments that make each dmcgb run evaluate under every condition of
#: :data:`DMCGB_EVAL_CONDITIONS`: rl-zoo3's own evaluation env is the training env with the test videos, which
#: without distraction is the clean scene (``evaluations.npz``); the DMC-GB modes are further conditions
#: (``evaluations_color_hard.npz``, ``evaluations_video_hard.npz``, sb3_dsr.zoo.conditions) with the run's
#: episodes per evaluation and paired reset seeds. One ``-params`` group: rl-zoo3 keeps only the last one given.
DMCGB_EVAL_ARGS: tuple[str, ...] = (
    "-params",
    "eval_conditions:dict("
    + ", ".join(f"{name}=dict(kwargs={kwargs!r})" for name, kwargs in DMCGB_EVAL_CONDITIONS.items() if kwargs)
    + ")",
)


def dmcgb_grid() -> list[RunSpec]:
    """DMC-GB's protocol on walker-walk: 3 seeds x {drq, svea, drq_dsr}, trained on the clean scene for 500K agent
    steps at action repeat 4 (2M frames), evaluated every 10K agent steps (40K frames) under
    :data:`DMCGB_EVAL_CONDITIONS` (clean, color_hard, video_hard). The algorithms' own YAML settings otherwise
    (replay 100K, where DMC-GB keeps all 500K steps; 10 evaluation episodes, where DMC-GB runs 30)."""
    save_freq = 50_000 // DMCGB_ACTION_REPEAT  # a checkpoint every 50K frames, as the dmc grid
    return [
        RunSpec(
            algo,
            dmc_env(task),
            seed,
            n_timesteps=DMCGB_AGENT_STEPS,
            save_freq=save_freq,
            args=(*DMCGB_TRAIN_OVERRIDES, *DMCGB_EVAL_ARGS),
        )
        for task in DMCGB_TASKS
        for seed in SEEDS
        for algo in DMCGB_ALGOS
    ]


#: The gen grid (results/gen/PROTOCOL.md, fixed before its first run): 50K frames at action repeat 2 for both
#: tasks (the paper's code), the mini grid's 64x64 frames and batch 32, the encoder in bf16 on every run, and
#: evaluation every 10K frames under four conditions (:data:`GEN_EVAL_CONDITIONS`).
GEN_FRAMES = 50_000
GEN_ACTION_REPEAT = 2
GEN_PRECISION = "bf16"
GEN_POLICY_KWARGS = f"dict(net_arch=[1024, 1024], features_dim=50, encoder_kwargs=dict(precision='{GEN_PRECISION}'))"
#: The conditions beside rl-zoo3's test-video evaluation (10 episodes), with their episodes per evaluation
#: (sb3_dsr.zoo.conditions: train = the training videos, clean = no distraction, dcs_hard = the test videos with
#: the Distracting Control Suite's camera and colour distractions at "hard"); reset seeds paired across them.
GEN_EVAL_CONDITIONS = "dict(train=10, clean=5, dcs_hard=5)"
GEN_OVERRIDES = (
    "--env-kwargs", f"action_repeat:{GEN_ACTION_REPEAT}", "size:64", "distraction:'hard'", "protocol:'paper'",
    "videos:'train'",
    # One -params group: rl-zoo3 keeps only the last one given.
    "-params", "batch_size:32", f"policy_kwargs:{GEN_POLICY_KWARGS}", f"eval_conditions:{GEN_EVAL_CONDITIONS}",
    "--eval-freq", str(10_000 // GEN_ACTION_REPEAT), "--eval-episodes", "10",
)  # fmt: skip
GEN_SEEDS = {"walker-walk": (0, 1, 2, 3, 4), "finger-spin": (0, 1, 2)}
#: finger-spin joins the gen grid only if the DrQ pilot's final evaluation on the training videos reaches this.
FINGER_SPIN_PILOT_THRESHOLD = 100.0
#: Precision every run of a grid must compute in, and so the CPU it may run on ("bf16": native bf16 only).
GRID_PRECISION = {"gen": GEN_PRECISION}


def _gen_run(algo: str, task: str, seed: int) -> RunSpec:
    return RunSpec(
        algo, dmc_env(task), seed, n_timesteps=GEN_FRAMES // GEN_ACTION_REPEAT, save_freq=2_500, args=GEN_OVERRIDES
    )


def finger_spin_pilot(results: str | None) -> tuple[RunSpec, float | None]:
    """The finger-spin pilot (DrQ, seed 0, the gen grid's settings) and its final evaluation return on the
    training videos in ``results`` (``None`` while it has not finished there)."""
    import numpy as np

    from sb3_dsr.zoo.conditions import condition_file

    pilot = _gen_run("drq", "finger-spin", 0)
    if results is None:
        return pilot, None
    path = os.path.join(results, pilot.name, condition_file("train"))
    if not os.path.isfile(os.path.join(results, pilot.name, "runner.json")) or not os.path.isfile(path):
        return pilot, None
    with np.load(path) as evaluations:
        return pilot, float(np.mean(evaluations["results"][-1]))


def gen_grid(results: str | None = None) -> list[RunSpec]:
    """The pre-registered generalisation grid (results/gen/PROTOCOL.md): the finger-spin pilot first, then
    walker-walk seeds 0-4 of DrQDSR and DrQ (the primary task), then, once the pilot is in ``results`` with a
    final training-video return of at least :data:`FINGER_SPIN_PILOT_THRESHOLD`, finger-spin seeds 0-2 of both
    (the pilot is DrQ's seed 0)."""
    pilot, pilot_return = finger_spin_pilot(results)
    runs = [pilot]
    for seed in GEN_SEEDS["walker-walk"]:
        runs += [_gen_run(algo, "walker-walk", seed) for algo in ("drq_dsr", "drq")]
    if pilot_return is not None and pilot_return >= FINGER_SPIN_PILOT_THRESHOLD:
        runs += [
            _gen_run(algo, "finger-spin", seed)
            for seed in GEN_SEEDS["finger-spin"]
            for algo in ("drq_dsr", "drq")
            if (algo, seed) != ("drq", 0)
        ]
    return runs


GRIDS = {
    "dmc": dmc_grid,
    "driving": driving_grid,
    "mini": mini_grid,
    "smoke": smoke_grid,
    "dmcgb": dmcgb_grid,
    "gen": gen_grid,
    "update_order": update_order_grid,
    "dmc_terms": dmc_terms_grid,
}


def grid(name: str, results: str | None = None) -> list[RunSpec]:
    """The runs of grid ``name`` (one of :data:`GRIDS`); ``results`` is its results tree, which a grid whose
    runs depend on earlier results (gen's finger-spin rule) reads."""
    if name not in GRIDS:
        raise ValueError(f"Unknown grid {name!r}: choose one of {sorted(GRIDS)}.")
    return GRIDS[name](results) if name == "gen" else GRIDS[name]()


def select(
    specs: Sequence[RunSpec],
    algos: Sequence[str] | None = None,
    envs: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
) -> list[RunSpec]:
    """The runs of ``specs`` with one of ``algos`` (an algorithm, or a variant's label), ``envs`` and ``seeds`` (None: any). An env is a Gymnasium ID
    or a DistractingDMC task name (``walker-stand``). A value that no run of ``specs`` has raises ValueError
    naming the values there are, so that a typo does not select nothing in silence."""
    grid_algos, grid_envs, grid_seeds = (
        {s.label for s in specs} | {s.algo for s in specs},
        {s.env for s in specs},
        {s.seed for s in specs},
    )
    wanted_envs = None if envs is None else [env if env in grid_envs else dmc_env(env) for env in envs]
    for flag, given, there in (
        ("--algos", algos, grid_algos),
        ("--envs", wanted_envs, grid_envs),
        ("--seeds", seeds, grid_seeds),
    ):
        unknown = [value for value in given or () if value not in there]
        if unknown:
            names = ", ".join(str(v) for v in unknown)
            raise ValueError(f"{flag} {names}: not in this grid; it has {', '.join(map(str, sorted(there)))}")
    return [
        spec
        for spec in specs
        if (algos is None or spec.algo in algos or spec.label in algos)
        and (wanted_envs is None or spec.env in wanted_envs)
        and (seeds is None or spec.seed in seeds)
    ]
