"""Markdown tables and learning curves from finished runs: per task and algorithm, and aggregated over tasks.

    python -m sb3_dsr.experiments.report DIR [DIR ...] [--out reports/NAME] [--reps 50000] [--interval welch]
        [--grid NAME]

Reads every run below the DIRs: a results tree (``results/<grid>/<algo>/<env>/seed_<n>/``, written by the
runner's collect step) or rl-zoo3 log folders (``<algo>/<env>_<id>/``). A run is a folder with an
``evaluations.npz``; its algorithm, env, seed and env kwargs come from sb3-dsr's ``sb3_dsr_run.json``,
else from rl-zoo3's ``<env>/config.yml`` and ``<env>/args.yml`` and the folder names; its action repeat from
those env kwargs, else the env's default for the task (:data:`envs.DMC_TASKS`). Every budget is stated in
both units: environment frames and agent steps (frames = agent steps x action repeat). It writes into
``--out``:

* ``report.md``: per task and algorithm the mean and standard error over seeds of the best evaluation
  (the paper's Table 1 number: best mean return over the evaluations) and of the final evaluation; each
  algorithm against DrQ per task: the difference of means with a 95% interval (Welch's by default,
  :mod:`sb3_dsr.experiments.stats`), Welch's p-value and its Holm adjustment; for tasks with per-episode
  metrics (``metric_*`` arrays, e.g. the driving task's Table 2 columns) the same columns at the final
  evaluation; then, per suite, the interquartile mean (IQM) over tasks x seeds with a 95%
  stratified-bootstrap interval and the probability of improvement over DrQ (rliable's definitions), of
  returns divided by 1000 for DistractingDMC (its maximum return) and of raw returns otherwise, every
  algorithm over the same tasks and number of seeds (:func:`common_tasks`; what that leaves out of a grid
  in progress is listed). Every results table states the smallest difference its seeds could detect
  (80% power, two-sided 5% level, at the observed spread);
* ``learning_curves.png`` (every task) and ``curve_<env>.png`` (one per task): evaluation return
  against environment frames (bottom axis) and agent steps (top axis), mean and standard error over seeds.
* where :mod:`sb3_dsr.experiments.evidence` has written them (``probe.json`` in a run's folder,
  ``tsne/*.json`` and ``.png``): the state probe and background-invariance scores per task and algorithm,
  mean and standard error over seeds, and the t-SNE figures (copied into ``--out``) with their pair distance
  ratios;
* where runs have evaluation conditions (``evaluations_<name>.npz`` beside ``evaluations.npz``, see
  :mod:`sb3_dsr.zoo.conditions`): per task and algorithm the return under each condition (final evaluation and
  mean of the last three), the generalisation ratio test/train and the distraction cost clean minus train,
  paired by seed; a run that lacks a condition its task's other runs (or its run file) have is listed as missing;
* where runs have them (``probe.json``'s ``state_matched`` section, or for runs whose probe predates it their
  grid's ``reread.json``, :mod:`sb3_dsr.analysis.reread`): the trained encoders' state-matched measures per task
  and algorithm (shift, retrieval with its chance level, transfer per state group) and, per task, each algorithm
  minus DrQ on the primary measures with a 95% interval, Welch's p, Holm over the primary family and the
  detectable difference; a run whose probe predates them and that no re-read covers is listed as such;
* for a grid with pre-registered endpoints (``--grid gen``: results/gen/PROTOCOL.md), first those endpoints
  as the protocol fixes them (:mod:`~sb3_dsr.experiments.report.endpoints`);
* where the runs ran: runs per CPU, device, encoder precision, torch version and code revision, from the
  machine record of each segment of the run files (:mod:`sb3_dsr.zoo.provenance`).

Modules: :mod:`~sb3_dsr.experiments.report.runs` (finding and reading runs, budgets, machines),
:mod:`~sb3_dsr.experiments.report.returns` (return tables, comparisons, aggregate),
:mod:`~sb3_dsr.experiments.report.conditions`, :mod:`~sb3_dsr.experiments.report.representations` (probe,
state-matched, t-SNE), :mod:`~sb3_dsr.experiments.report.endpoints` (the gen grid's protocol), :mod:`~sb3_dsr.experiments.report.curves` and :mod:`~sb3_dsr.experiments.report.document`
(``report.md`` and the command line); every name is importable from this package as before.

Evaluations are those rl-zoo3 made during training (sb3-dsr's YAML: every 10K frames, 10 episodes, on the
test videos). "Best" numbers pick the best of many noisy evaluations and are optimistic; "final" is not.
"""

from __future__ import annotations

from sb3_dsr.experiments.report.conditions import (  # noqa: F401
    CONDITION_ORDER,
    LAST_EVALUATIONS,
    TEST_CONDITION,
    ConditionEvaluations,
    conditions_tables,
    run_conditions,
)
from sb3_dsr.experiments.report.curves import plot_curves  # noqa: F401
from sb3_dsr.experiments.report.document import ENDPOINT_GRIDS, main, write_report  # noqa: F401
from sb3_dsr.experiments.report.endpoints import gen_endpoints_section  # noqa: F401
from sb3_dsr.experiments.report.representations import (  # noqa: F401
    PROBE_COLUMNS,
    REREAD_FILE,
    STATE_MATCHED_COLUMNS,
    STATE_MATCHED_TRANSFER_COLUMNS,
    StateMatchedRun,
    probe_table,
    state_matched_runs,
    state_matched_tables,
    tsne_table,
)
from sb3_dsr.experiments.report.returns import (  # noqa: F401
    BASELINE_ALGO,
    aggregate_table,
    common_tasks,
    comparison_table,
    score_matrix,
    task_table,
)
from sb3_dsr.experiments.report.runs import (  # noqa: F401
    DMC_MAX_RETURN,
    Run,
    _count_label,
    budget,
    find_runs,
    machines_table,
    mean_and_se,
    normalized_score,
)

__all__ = [
    "ENDPOINT_GRIDS",
    "ConditionEvaluations",
    "Run",
    "StateMatchedRun",
    "aggregate_table",
    "common_tasks",
    "budget",
    "comparison_table",
    "conditions_tables",
    "find_runs",
    "gen_endpoints_section",
    "mean_and_se",
    "normalized_score",
    "plot_curves",
    "probe_table",
    "run_conditions",
    "state_matched_runs",
    "state_matched_tables",
    "task_table",
    "tsne_table",
    "write_report",
]
