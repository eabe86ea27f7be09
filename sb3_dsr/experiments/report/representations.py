"""What the encoders keep: the state probe, the state-matched measures and the t-SNE figures."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sb3_dsr.common.atomic import copy_atomic
from sb3_dsr.experiments import stats
from sb3_dsr.experiments.grids import VARIANT_SEPARATOR
from sb3_dsr.experiments.report.returns import BASELINE_ALGO
from sb3_dsr.experiments.report.runs import _count, _default_action_repeat, _fmt, _span, _with_variant, mean_and_se

#: The probe scores the report shows: (column, target group, metric), from each run's ``probe.json``.
PROBE_COLUMNS = (
    ("qpos, test transfer", "qpos", "test_transfer"),
    ("qpos, test cross-fit", "qpos", "test_crossfit"),
    ("qvel, test transfer", "qvel", "test_transfer"),
    ("task, test transfer", "task", "test_transfer"),
    ("reward, test transfer", "reward", "test_transfer"),
)


def _probe_files(roots: Iterable[str | Path]) -> list[dict[str, Any]]:
    """The probe results below ``roots`` (written by :mod:`sb3_dsr.experiments.evidence`), with their algorithm."""
    found = []
    for root in roots:
        for path in sorted(Path(root).rglob("probe.json")):
            result = json.loads(path.read_text())
            run_file = path.parent / "sb3_dsr_run.json"
            run = json.loads(run_file.read_text()) if run_file.is_file() else {}
            model = result.get("model", {})
            seed = run.get("seed", model.get("seed"))
            found.append(
                {
                    "env": result["env"],
                    "algo": _with_variant(run.get("algo") or model.get("algo") or "?", path.parent),
                    "seed": None if seed is None else int(seed),
                    "path": path.parent,
                    "result": result,
                }
            )
    return found


def probe_table(roots: Iterable[str | Path]) -> str | None:
    """Markdown: per task and algorithm, the state probe's normalised MSE and the background-variance share of
    the trained encoder and of its random initialisation (the floor), mean ± s.e. over seeds; with the
    training budget of the probed models in frames and agent steps."""
    found = _probe_files(roots)
    if not found:
        return None
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for item in found:
        groups[(item["env"], item["algo"])].append(item)
    header = [name for name, _, _ in PROBE_COLUMNS] + ["background share, test videos", "latent std, test videos"]
    lines = [
        "| task | algorithm | encoder | seeds | model at | " + " | ".join(header) + " |",
        "|---|---|---|---|---|" + "---|" * len(header),
    ]
    for (env, algo), group in sorted(groups.items()):
        model_at = _probed_budget(env, group)
        for encoder in ("trained", "init"):
            cells = []
            for _, target, metric in PROBE_COLUMNS:
                values = [
                    item["result"]["probe"][encoder]["targets"][target][metric]
                    for item in group
                    if target in item["result"]["probe"][encoder]["targets"]
                ]
                cells.append(_fmt(*mean_and_se([v for v in values if v is not None]), digits=3))
            shares = [item["result"]["invariance"][encoder].get("test_videos") for item in group]
            cells.append(_fmt(*mean_and_se([v for v in shares if v is not None]), digits=3))
            stds = [item["result"]["probe"][encoder]["latent_std"]["test"] for item in group]
            cells.append(_fmt(*mean_and_se(stds), digits=3))
            label = "trained" if encoder == "trained" else "random init"
            lines.append(f"| {env} | {algo} | {label} | {len(group)} | {model_at} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _probed_budget(env: str, group: Sequence[dict[str, Any]]) -> str:
    """The training budget of the probed models (``model.num_timesteps`` of ``probe.json``, agent steps) in both
    units; "?" where a probe file does not record it."""
    steps, frames = [], []
    for item in group:
        done = item["result"].get("model", {}).get("num_timesteps")
        if done is None:
            return "?"
        repeat = (item["result"].get("env_kwargs") or {}).get("action_repeat") or _default_action_repeat(env)
        steps.append(int(done))
        frames.append(int(done) * int(repeat))
    return f"{_span(frames)} frames ({_span(steps)} agent steps)"


# ------------------------------------------------------------------------------------- state-matched measures
#: What a re-read of a grid's saved t-SNE latents writes into its results folder (:mod:`sb3_dsr.analysis.reread`).
REREAD_FILE = "reread.json"
#: The shift and retrieval columns of the state-matched table: (column, measure path within an encoder's entry).
STATE_MATCHED_COLUMNS = (
    ("shift train-test", "shift.train_test"),
    ("shift train-clean", "shift.train_clean"),
    ("shift test-clean", "shift.test_clean"),
    ("retrieval test -> train", "retrieval.test_to_train"),
    ("retrieval clean -> train", "retrieval.clean_to_train"),
)
#: The transfer columns, per state group: read-out fit on training-video renders, scored on test-video renders.
STATE_MATCHED_TRANSFER_COLUMNS = (
    ("qpos", "transfer.qpos.train_to_test"),
    ("qvel", "transfer.qvel.train_to_test"),
    ("task", "transfer.task.train_to_test"),
)
#: Which direction of a primary measure is better, as the files spell it.
_DIRECTIONS = ("lower", "higher")


@dataclass
class StateMatchedRun:
    """One run's state-matched measures of its trained encoder: from its ``probe.json`` (``state_matched``
    section) or, for a run whose probe predates them, from its grid's ``reread.json``."""

    env: str
    algo: str
    seed: int | None
    path: Path  # the run's results folder
    source: str  # "probe" or "re-read"
    measures: dict[str, float]  # flat measure path (e.g. "shift.train_test") -> value
    primary: dict[str, str]  # primary measure path -> which direction is better ("lower" or "higher")
    states: int | None  # the number of states the measures were computed on
    fingerprint: str | None  # the fixed set's fingerprint (probe only: the same states have the same one)
    probe: dict[str, Any] = field(default_factory=dict)  # the run's probe.json ({} if none): the model's budget


def _flatten_measures(measures: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """``{"transfer.qpos.train_to_test": x, "shift.train_test": y, ...}`` of an encoder's nested measures; the
    per-dimension scores and missing (``None``) values are left out."""
    flat: dict[str, float] = {}
    for key, value in measures.items():
        if key == "per_dim":
            continue
        if isinstance(value, dict):
            flat.update(_flatten_measures(value, f"{prefix}{key}."))
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            flat[f"{prefix}{key}"] = float(value)
    return flat


def _primary_of(items: Sequence[dict[str, Any]], source: Path) -> dict[str, str]:
    """The ``primary`` list of a probe's section or a re-read as ``{measure: better}``, in its order."""
    primary = {}
    for item in items:
        if item.get("better") not in _DIRECTIONS:
            raise ValueError(
                f"{source}: primary measure {item.get('measure')!r} says better is {item.get('better')!r}, not one "
                f"of {_DIRECTIONS}: the file is not one sb3_dsr.analysis wrote; run its probe or re-read again."
            )
        primary[str(item["measure"])] = str(item["better"])
    return primary


def state_matched_runs(roots: Iterable[str | Path]) -> tuple[list[StateMatchedRun], list[str], list[Path]]:
    """The state-matched measures of every run below ``roots``.

    A run's own ``probe.json`` section is used where it has one; else its grid's ``reread.json`` entry (a run
    listed there by its latents file), without the transfer scores (:func:`state_matched_tables` says why).

    :return: ``(runs, predating, rereads)``: the runs sorted by env, algo and seed; a label for each run whose
        ``probe.json`` has no ``state_matched`` section and that no re-read covers; the re-read files used
    """
    covered: dict[Path, tuple[Path, dict[str, Any], dict[str, Any], Path]] = {}
    reread_files = []
    for root in roots:
        for path in sorted(Path(root).rglob(REREAD_FILE)):
            reread = json.loads(path.read_text())
            reread_files.append(path)
            for entry in reread.get("runs", []):
                folder = (path.parent / entry["file"]).parent
                covered[folder.resolve()] = (path, reread, entry, folder)
    runs, predating, probed = [], [], set()
    for item in _probe_files(roots):
        section, folder = item["result"].get("state_matched"), item["path"]
        if section is None:
            if folder.resolve() not in covered:
                predating.append(f"{item['algo']} {item['env']} seed {item['seed']} ({folder})")
            continue
        probed.add(folder.resolve())
        described = section.get("set", {})
        runs.append(
            StateMatchedRun(
                env=item["env"],
                algo=item["algo"],
                seed=item["seed"],
                path=folder,
                source="probe",
                measures=_flatten_measures(section["trained"]),
                primary=_primary_of(section.get("primary", []), folder / "probe.json"),
                states=described.get("states"),
                fingerprint=described.get("fingerprint"),
                probe=item["result"],
            )
        )
    used: set[Path] = set()
    for resolved, (path, reread, entry, folder) in covered.items():
        if resolved in probed:
            continue  # its own probe measured the task's fixed set
        used.add(path)
        probe_file = folder / "probe.json"
        measures = _flatten_measures(entry["measures"])
        runs.append(
            StateMatchedRun(
                env=entry["env"],
                algo=entry["algo"],
                seed=entry.get("seed"),
                path=folder,
                source="re-read",
                measures={k: v for k, v in measures.items() if not k.startswith("transfer.")},
                primary=_primary_of(reread.get("primary", []), path),
                states=reread.get("states", {}).get(entry["env"], {}).get("states"),
                fingerprint=None,
                probe=json.loads(probe_file.read_text()) if probe_file.is_file() else {},
            )
        )
    runs.sort(key=lambda r: (r.env, r.algo, -1 if r.seed is None else r.seed, str(r.path)))
    return runs, predating, [path for path in reread_files if path in used]


def _measure_values(group: Sequence[StateMatchedRun], measure: str) -> list[float]:
    return [run.measures[measure] for run in group if measure in run.measures]


def _measure_cell(group: Sequence[StateMatchedRun], measure: str) -> str:
    """Mean ± s.e. over the group's seeds that have ``measure``, with their count where some lack it."""
    values = _measure_values(group, measure)
    cell = _fmt(*mean_and_se(values), digits=3)
    return cell if len(values) in (0, len(group)) else f"{cell} ({_count(len(values), 'seed')})"


def _merged_primary(group: Sequence[StateMatchedRun]) -> dict[str, str]:
    """The primary measures of the runs (in their files' order), refused where two files disagree on a direction."""
    merged: dict[str, str] = {}
    for run in group:
        for measure, better in run.primary.items():
            if merged.setdefault(measure, better) != better:
                raise ValueError(
                    f"{run.path}: {measure} is better {better}, another run's file says {merged[measure]}: the "
                    "runs were measured by different versions of sb3_dsr.analysis; measure them again."
                )
    return merged


def _variant_base(algo: str) -> str | None:
    """The algorithm a named variant's label is of (``drq_dsr`` for ``drq_dsr-joint``), or None: a variant is
    compared with its own algorithm as well as with the baseline."""
    base, separator, _ = algo.partition(VARIANT_SEPARATOR)
    return base if separator else None


def state_matched_tables(
    roots: Iterable[str | Path],
    baseline: str = BASELINE_ALGO,
    method: str = stats.DEFAULT_DIFFERENCE_METHOD,
    seed: int = 0,
) -> str | None:
    """Markdown: the trained encoders' state-matched measures (:func:`state_matched_runs`).

    First, per task and algorithm, the mean ± s.e. over seeds of the shift and retrieval scores
    (:data:`STATE_MATCHED_COLUMNS`, with retrieval's chance level) and of the transfer scores
    (:data:`STATE_MATCHED_TRANSFER_COLUMNS`), with the probed models' budget. Then, per task, each algorithm
    minus ``baseline``, and a named variant minus its own algorithm (``drq_dsr-joint``
    minus ``drq_dsr``), on each primary measure (the files' ``primary`` lists, with the direction that is better):
    the difference of means with its 95% interval by ``method`` (:func:`stats.difference_interval`; the seeds of
    two algorithms are different runs, so nothing is paired), Welch's p-value, its Holm adjustment over the
    primary measures of that task and algorithm (:func:`stats.holm`), the smallest difference detectable at 80%
    power (:func:`stats.minimum_detectable_difference` at the pooled spread) and the verdict (detected where the
    Holm-adjusted p is below 0.05, in the direction the file calls better). Then notes: measures that could not
    be compared, what a re-read leaves out, runs whose probe predates the measures. ``None`` if no run below
    ``roots`` has a probe or a re-read.
    """
    runs, predating, rereads = state_matched_runs(roots)
    if not runs and not predating:
        return None
    groups: dict[tuple[str, str], list[StateMatchedRun]] = defaultdict(list)
    for run in runs:
        groups[(run.env, run.algo)].append(run)
    groups = dict(sorted(groups.items()))
    primary_all = _merged_primary(runs)
    header = [name for name, _ in STATE_MATCHED_COLUMNS]
    parts = [
        "Primary family: " + ", ".join(f"`{m}` ({better} is better)" for m, better in primary_all.items()) + "."
        if primary_all
        else "No run has state-matched measures.",
    ]
    notes: list[str] = []
    if groups:
        lines = [
            "| task | algorithm | seeds | model at | states (source) | " + " | ".join(header) + " | chance |",
            "|---|---|---|---|---|" + "---|" * (len(header) + 1),
        ]
        for (env, algo), group in groups.items():
            sources = ", ".join(sorted({f"{run.states} ({run.source})" for run in group}))
            chance = sorted({round(1 / v) for v in _measure_values(group, "retrieval.chance") if v > 0})
            cells = [_measure_cell(group, measure) for _, measure in STATE_MATCHED_COLUMNS]
            lines.append(
                f"| {env} | {algo} | {len(group)} | {_probed_budget(env, [{'result': r.probe} for r in group])} | "
                f"{sources} | " + " | ".join(cells) + f" | {', '.join(f'1/{n}' for n in chance) or 'n/a'} |"
            )
        parts += ["", "\n".join(lines)]
        with_transfer = {
            key: group
            for key, group in groups.items()
            if any(_measure_values(group, m) for _, m in STATE_MATCHED_TRANSFER_COLUMNS)
        }
        if with_transfer:
            lines = [
                "| task | algorithm | seeds | "
                + " | ".join(f"transfer {name}, train -> test" for name, _ in STATE_MATCHED_TRANSFER_COLUMNS)
                + " |",
                "|---|---|---|" + "---|" * len(STATE_MATCHED_TRANSFER_COLUMNS),
            ]
            for (env, algo), group in with_transfer.items():
                cells = [_measure_cell(group, measure) for _, measure in STATE_MATCHED_TRANSFER_COLUMNS]
                lines.append(f"| {env} | {algo} | {len(group)} | " + " | ".join(cells) + " |")
            parts += ["", "\n".join(lines)]
        for env in sorted({env for env, _ in groups}):
            prints = sorted({r.fingerprint for r in runs if r.env == env and r.fingerprint is not None})
            if len(prints) > 1:
                notes.append(
                    f"{env}: the runs' state sets differ (fingerprints {', '.join(prints)}), so their measures are "
                    "not on the same states."
                )
        rows = []
        comparisons = [
            (env, algo, reference_algo)
            for env, algo in groups
            for reference_algo in dict.fromkeys((baseline, _variant_base(algo)))
            if reference_algo is not None and algo != reference_algo and (env, reference_algo) in groups
        ]
        for env, algo, reference_algo in comparisons:
            group, reference = groups[(env, algo)], groups[(env, reference_algo)]
            family, skipped = [], []
            for measure, better in _merged_primary(group + reference).items():
                x, y = _measure_values(group, measure), _measure_values(reference, measure)
                if len(x) < 2 or len(y) < 2:
                    skipped.append(measure)
                    continue
                difference = stats.difference_interval(x, y, method=method, seed=seed)
                detectable = stats.minimum_detectable_difference(stats.pooled_sd(x, y), len(x), len(y))
                family.append((measure, better, difference, detectable))
            adjusted = stats.holm([item[2].p_value for item in family]) if family else []
            spent = _probed_budget(env, [{"result": r.probe} for r in group + reference])
            for (measure, better, difference, detectable), holm_p in zip(family, adjusted, strict=True):
                if holm_p < stats.ALPHA:
                    winner = algo if (difference.estimate < 0) == (better == "lower") else reference_algo
                    verdict = f"{winner} better"
                else:
                    verdict = "no detected difference"
                rows.append(
                    f"| {env} | {algo} | {reference_algo} | {difference.n_x} vs {difference.n_y} | {spent} | "
                    f"{measure} | {better} | "
                    f"{difference.estimate:+.3f} [{difference.low:+.3f}, {difference.high:+.3f}] | "
                    f"{difference.p_value:.3f} | {holm_p:.3f} | {detectable:.3f} | {verdict} |"
                )
            if skipped:
                why = " (a re-read has no transfer scores, below)" if any(r.source == "re-read" for r in group) else ""
                notes.append(
                    f"{env}, {algo} against {reference_algo}: Holm over the "
                    f"{_count(len(family), 'primary measure')} "
                    f"compared; not compared, fewer than 2 seeds with a value on a side{why}: {', '.join(skipped)}."
                )
        if rows:
            parts += [
                "",
                "\n".join(
                    [
                        "| task | algorithm | against | seeds | model at | measure | better | difference of "
                        "means [95% CI] | Welch p | Holm p | detectable difference (80% power) | verdict |",
                        "|---|---|---|---|---|---|---|---|---:|---:|---:|---|",
                        *rows,
                    ]
                ),
            ]
    for path in rereads:
        reread = json.loads(path.read_text())
        sets = "; ".join(
            f"{env}: {entry.get('states')} states of {len(entry.get('episodes', []))} episodes"
            for env, entry in sorted(reread.get("states", {}).items())
        )
        notes.append(
            f"{path}: a re-read of the runs' saved t-SNE latents on the random-action states they share ({sets}). "
            "Its transfer scores are left out: the probe holds out whole episodes, so with this few it is fit on "
            "one episode and scored on another, and the file lists transfer that generalises across episodes as "
            "not recomputable. Not in the file, as it says: "
            + "; ".join(f"{what}: {why}" for what, why in reread.get("not_recomputable", {}).items())
            + "."
        )
    notes += [f"no state-matched measures: probe predates them: {label}" for label in predating]
    if notes:
        parts += ["", *[f"- {note}" for note in notes]]
    return "\n".join(parts)


def tsne_table(roots: Iterable[str | Path], out_dir: Path) -> tuple[str, list[Path]] | None:
    """Markdown: the t-SNE figures below ``roots`` (copied into ``out_dir``) with each panel's pair distance
    ratio; ``None`` if there are none."""
    rows, pictures = [], []
    for root in roots:
        for path in sorted(Path(root).rglob("tsne/*.json")):
            stats = json.loads(path.read_text())
            png = path.with_suffix(".png")
            if png.is_file():
                target = out_dir / f"tsne_{png.stem}.png"
                copy_atomic(png, target)
                pictures.append(target)
            for label, panel in stats["panels"].items():
                rows.append(
                    f"| {stats['env']} | {stats.get('run_seed', '')} | {label} | {panel['pair_distance_ratio']:.3f} "
                    f"| {panel['tsne_pair_distance_ratio']:.3f} | {stats['states']} |"
                )
    if not rows:
        return None
    lines = [
        "| task | seed | algorithm | pair distance ratio (latent) | pair distance ratio (t-SNE plane) | states |",
        "|---|---|---|---|---|---|",
        *rows,
    ]
    return "\n".join(lines), pictures


# ---------------------------------------------------------------------------------------------------- plots
