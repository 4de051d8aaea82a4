"""Reports rebuilt from result files, and the whole-study report composed from the stage reports.

Nothing is recomputed here: every number and figure comes from a file a stage wrote. Before
anything is drawn the files are classified (by their ``schema``), loaded with their own
validating readers, and checked against each other (:func:`check_consistency`); a report whose
inputs are missing or inconsistent fails with a one-line :class:`~mrba_tune.errors.ConfigError`
(exit code 3) instead of drawing wrong figures.

Result files and what they give:

- motor model YAML (``mrba-tune/motor-model/1``): parameters with standard errors and 95%
  intervals, the recorded fit, parameter correlations;
- drive logs (CSV/Parquet): a table and a figure per log, checked against the model's channels;
- validation JSON (``mrba-tune/validation/1``): fit %, residual tests, and Fig. 4 and the
  correlation figures when the JSON holds its traces;
- metrics JSON (``mrba-tune/metrics/1``): Table 1 (paper layout, reductions), per-run metrics;
- simulation series, JSON or ``.json.gz`` (``mrba-tune/simulation/1``, written by
  :func:`write_simulation_series`): the simulation report (Fig. 5, Fig. 6, observer, voltages);
- tuning JSON (``mrba-tune/tuning/1``): the tuning report (sweeps, history, comparisons);
- gain files (``mrba-tune/gains/1``): gains, observer, safety record, checksum;
- human trajectories and the study file: hashed into the provenance.

Consistency checks (each a ConfigError naming both files and the fix):

- every channel of a drive log and of a validation JSON is a channel of the motor model;
- a gain file's ``provenance.model_sha256`` equals the SHA-256 of the motor model given;
- a metrics JSON that names the gain file it was simulated with (``provenance.gains_sha256``,
  ``provenance.gains_checksum``, or the same keys at top level) names one of the gain files
  given, and one that names its model (``provenance.model_sha256``) names the model given;
- a simulation series file's recorded model and gain file match those given, and a metrics
  file of the same runs holds the metrics those runs give (recomputed from the series);
- the tuned gains in a tuning JSON equal those of the gain file of the same controller.

A metrics JSON that does not name its gain file cannot be checked against one; the report then
says so in a warning paragraph of its provenance section.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrba_tune.errors import ConfigError
from mrba_tune.report.document import Report
from mrba_tune.report.table_1 import table_1_rows

PathLike = str | os.PathLike[str]

KINDS = ("auto", "identification", "validation", "simulation", "tuning", "gains", "study")
_SCHEMA_KINDS = {
    "mrba-tune/motor-model/1": "model",
    "mrba-tune/validation/1": "validation",
    "mrba-tune/metrics/1": "metrics",
    "mrba-tune/tuning/1": "tuning",
    "mrba-tune/gains/1": "gains",
    "mrba-tune/gains/2": "gains",
    "mrba-tune/gains/3": "gains",
    "mrba-tune/simulation/1": "simulation",
}
#: Schema of the simulation series file (:func:`write_simulation_series`).
SIMULATION_SCHEMA = "mrba-tune/simulation/1"
#: Relative tolerance when comparing metrics recomputed from series with a metrics file.
METRICS_MATCH_RELATIVE_TOLERANCE = 1e-9
#: Metrics compared between a simulation series file and a metrics file.
_COMPARED_METRICS = (
    "mean_abs_ex_cm",
    "mean_abs_ey_cm",
    "max_abs_ex_cm",
    "max_abs_ey_cm",
    "rms_error_cm",
    "samples_after_onset",
)
_LOG_SUFFIXES = (".csv", ".parquet", ".pq")
_TRAJECTORY_SUFFIXES = (".c3d", ".bvh", ".trc")
#: Relative tolerance when comparing tuned gains in a tuning JSON with a gain file.
GAIN_MATCH_RELATIVE_TOLERANCE = 1e-9
#: Where a metrics JSON may name the gain file and model it was simulated with.
GAIN_REFERENCE_KEYS = ("gains_sha256", "gains_checksum")
MODEL_REFERENCE_KEYS = ("model_sha256",)

TABLE_1_ID = "table-1"
METRICS_RUNS_ID = "metrics-runs"
GAINS_TABLE_ID = "gain-files"


@dataclass(frozen=True)
class ResultFiles:
    """The result files of one report, sorted by kind (paths as given)."""

    model: str | None = None
    validation: tuple[str, ...] = ()
    metrics: tuple[str, ...] = ()
    tuning: str | None = None
    gains: tuple[str, ...] = ()
    logs: tuple[str, ...] = ()
    trajectories: tuple[str, ...] = ()
    study: str | None = None
    simulations: tuple[str, ...] = ()
    conditions: str | None = None  # the one-change table (mrba-tune conditions --json)

    def roles(self) -> dict[str, list[str]]:
        """Role -> paths, for :func:`mrba_tune.report.provenance.add_provenance`."""
        out = {
            "motor model": [self.model] if self.model else [],
            "drive log": list(self.logs),
            "validation result": list(self.validation),
            "human trajectory": list(self.trajectories),
            "metrics": list(self.metrics),
            "simulation series": list(self.simulations),
            "tuning result": [self.tuning] if self.tuning else [],
            "gain file": list(self.gains),
            "conditions table": [self.conditions] if self.conditions else [],
        }
        return {role: paths for role, paths in out.items() if paths}


@dataclass(frozen=True)
class LoadedResults:
    """The loaded, cross-checked result objects (see :func:`load_results`)."""

    files: ResultFiles
    model: Any = None  # MotorModel
    validation: tuple[Any, ...] = ()  # ValidationResult, one per file
    metrics: tuple[Any, ...] = ()  # MetricsReport, one per file
    tuning: Any = None  # TuningResult
    gains: tuple[Any, ...] = ()  # GainSet, one per file
    gain_checksums: tuple[str, ...] = ()
    logs: tuple[Any, ...] = ()  # DriveLog, one per file
    simulations: tuple[Any, ...] = ()  # SimulationStudy, one per series file
    notes: tuple[str, ...] = field(default_factory=tuple)
    #: Folder the report is written to: names in headings and tables are relative to it.
    base: str | None = None
    #: Raw content of the tuning JSON (keys the TuningResult does not carry, e.g.
    #: ``robustness_map``).
    tuning_extra: dict[str, Any] = field(default_factory=dict)

    def name(self, path: PathLike) -> str:
        """A short, relative name of ``path`` for headings and captions."""
        from mrba_tune.report.provenance import display_name

        return display_name(path, self.base)


# ------------------------------------------------------------------------------------------------
# Classify and load
# ------------------------------------------------------------------------------------------------


def _schema_of(path: Path) -> str | None:
    from mrba_tune.fileio import read_json, read_yaml

    content = read_json(path) if path.suffix.lower() == ".json" else read_yaml(path)
    if isinstance(content, dict) and isinstance(content.get("schema"), str):
        return str(content["schema"])
    return None


def classify_result_files(paths: Sequence[PathLike], study: PathLike | None = None) -> ResultFiles:
    """Sort result files by kind from their ``schema`` (YAML/JSON) or extension (logs).

    Raises
    ------
    ConfigError
        A file is missing, has an unknown schema or extension, or a kind that allows one file
        (model, tuning) is given twice.
    """
    kinds: dict[str, list[str]] = {
        k: []
        for k in ("model", "validation", "metrics", "tuning", "gains", "logs", "traj", "simulation")
    }
    for given in paths:
        path = Path(given)
        if not path.is_file():
            raise ConfigError(f"{path}: result file not found")
        suffix = (
            "".join(path.suffixes[-2:]).lower()
            if path.name.endswith(".gz")
            else (path.suffix.lower())
        )
        if suffix == ".json.gz":
            kinds["simulation"].append(str(given))
        elif suffix in (".json", ".yaml", ".yml"):
            schema = _schema_of(path)
            if schema not in _SCHEMA_KINDS:
                hint = " (a study file goes with --study)" if schema is None else ""
                raise ConfigError(
                    f"{path}: not a mrba-tune result file (schema {schema!r}){hint}; expected "
                    f"one of {sorted(_SCHEMA_KINDS)}"
                )
            kinds[_SCHEMA_KINDS[schema]].append(str(given))
        elif suffix in _LOG_SUFFIXES:
            kinds["traj" if _is_trajectory_csv(path) else "logs"].append(str(given))
        elif suffix in _TRAJECTORY_SUFFIXES:
            kinds["traj"].append(str(given))
        else:
            raise ConfigError(
                f"{path}: unknown result file type '{suffix}'; give model/gain YAML, "
                "validation/metrics/tuning JSON, drive logs (.csv/.parquet) or trajectories"
            )
    for single in ("model", "tuning"):
        if len(kinds[single]) > 1:
            raise ConfigError(
                f"{kinds[single][1]}: a second {single} file (first {kinds[single][0]}); a report "
                f"describes one {single}"
            )
    return ResultFiles(
        model=kinds["model"][0] if kinds["model"] else None,
        validation=tuple(kinds["validation"]),
        metrics=tuple(kinds["metrics"]),
        tuning=kinds["tuning"][0] if kinds["tuning"] else None,
        gains=tuple(kinds["gains"]),
        logs=tuple(kinds["logs"]),
        trajectories=tuple(kinds["traj"]),
        study=None if study is None else str(study),
        simulations=tuple(kinds["simulation"]),
    )


def _is_trajectory_csv(path: Path) -> bool:
    """A CSV whose header has x, y and heading is a human trajectory, not a drive log."""
    if path.suffix.lower() != ".csv":
        return False
    try:
        with open(path, encoding="utf-8") as handle:
            header = handle.readline()
    except (OSError, UnicodeDecodeError):
        return False
    columns = {c.strip() for c in header.split(",")}
    return {"x", "y", "heading"} <= columns


def load_results(
    files: ResultFiles,
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int | None = None,
) -> LoadedResults:
    """Load every result file with its own validating reader, then :func:`check_consistency`."""
    from mrba_tune.control.gains import GainSet, gains_checksum
    from mrba_tune.fileio import read_json, read_yaml, sha256_file
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.ident.validation import ValidationResult
    from mrba_tune.sim.metrics import MetricsReport
    from mrba_tune.tuner.tuning import TuningResult

    model = MotorModel.load(files.model) if files.model else None
    validation = []
    for path in files.validation:
        data = read_json(path)
        try:
            validation.append(ValidationResult.from_dict(data))
        except (KeyError, TypeError, ValueError) as error:
            raise ConfigError(f"{path}: malformed validation result ({error})") from None
    metrics = []
    for path in files.metrics:
        try:
            metrics.append(MetricsReport.from_dict(read_json(path)))
        except ConfigError as error:
            raise ConfigError(f"{path}: {error}") from None
        except (KeyError, TypeError, ValueError) as error:
            raise ConfigError(f"{path}: malformed metrics file ({error})") from None
    tuning = None
    tuning_extra: dict[str, Any] = {}
    if files.tuning:
        content = read_json(files.tuning)
        try:
            tuning = TuningResult.from_dict(content)
        except ConfigError as error:
            raise ConfigError(f"{files.tuning}: {error}") from None
        known = {f for f in TuningResult.__dataclass_fields__} | {"schema"}
        tuning_extra = {k: v for k, v in content.items() if k not in known}
    gains = []
    for path in files.gains:
        # The gain file's own checks (checksum, safety record) run when a robot would load it;
        # a report describes the file as it is, so only its structure is validated here.
        gains.append(GainSet.from_dict(read_yaml(path), str(path)))
    logs = []
    if files.logs:
        from mrba_tune.data.logs import read_drive_log

        options: dict[str, Any] = {"column_map": dict(column_map or {})}
        if counts_per_rev is not None:
            options["counts_per_rev"] = counts_per_rev
        logs = [read_drive_log(path, **options) for path in files.logs]
    loaded = LoadedResults(
        files=files,
        logs=tuple(logs),
        simulations=tuple(read_simulation_series(path) for path in files.simulations),
        model=model,
        validation=tuple(validation),
        metrics=tuple(metrics),
        tuning=tuning,
        gains=tuple(gains),
        gain_checksums=tuple(gains_checksum(g) for g in gains),
        tuning_extra=tuning_extra,
    )
    notes = check_consistency(
        loaded,
        model_sha256=sha256_file(files.model) if files.model else None,
        gain_sha256=tuple(sha256_file(p) for p in files.gains),
    )
    return LoadedResults(**{**loaded.__dict__, "notes": tuple(notes)})


# ------------------------------------------------------------------------------------------------
# Consistency checks
# ------------------------------------------------------------------------------------------------


def _channel_matches(channel: str, model_channels: Sequence[str], single: bool) -> bool:
    return channel in model_channels or ("axis" in model_channels and single)


def metrics_references(path: PathLike) -> dict[str, str]:
    """The gain-file and model references a metrics JSON records (key -> value).

    Looked up in ``provenance`` and at top level: :data:`GAIN_REFERENCE_KEYS` and
    :data:`MODEL_REFERENCE_KEYS`. A ``sha256:`` prefix is kept as written.
    """
    from mrba_tune.fileio import read_json

    data = read_json(path)
    found: dict[str, str] = {}
    places = [data]
    if isinstance(data.get("provenance"), dict):
        places.append(data["provenance"])
    for place in places:
        for key in (*GAIN_REFERENCE_KEYS, *MODEL_REFERENCE_KEYS):
            if isinstance(place.get(key), str):
                found[key] = place[key]
    return found


def _bare(digest: str) -> str:
    return digest.removeprefix("sha256:")


def check_consistency(
    loaded: LoadedResults,
    model_sha256: str | None = None,
    gain_sha256: Sequence[str] = (),
) -> list[str]:
    """Check the result files against each other; return notes on what could not be checked.

    Raises
    ------
    ConfigError
        Missing or inconsistent inputs (see the module docstring for the list of checks).
    """
    files = loaded.files
    notes: list[str] = []
    model_channels = tuple(loaded.model.channel_names) if loaded.model is not None else ()
    if (files.logs or files.validation) and loaded.model is None:
        raise ConfigError(
            f"{(files.logs or files.validation)[0]}: drive logs and validation results need the "
            "motor model they describe; add the model YAML to the result files"
        )
    for path, log in zip(files.logs, loaded.logs, strict=True):
        single = len(log.channel_names) == 1
        for channel in log.channel_names:
            if not _channel_matches(channel, model_channels, single):
                raise ConfigError(
                    f"{path}: channel '{channel}' is not in the motor model {files.model} "
                    f"(channels {list(model_channels)}); give the model identified from "
                    "logs of this drive"
                )
    for path, result in zip(files.validation, loaded.validation, strict=True):
        log_channels: dict[str, set[str]] = {}
        for entry in result.channels:
            log_channels.setdefault(entry.log, set()).add(entry.channel)
        for log_name, channels in log_channels.items():
            for channel in sorted(channels):
                if not _channel_matches(channel, model_channels, len(channels) == 1):
                    raise ConfigError(
                        f"{path}: validation of channel '{channel}' (log {log_name}) does not "
                        f"match the motor model {files.model} (channels {list(model_channels)}); "
                        "give the model that was validated"
                    )
        if loaded.model is not None and result.structure != loaded.model.structure:
            raise ConfigError(
                f"{path}: validates a '{result.structure}' model but {files.model} is "
                f"'{loaded.model.structure}'; give the model that was validated"
            )
    for path, gains in zip(files.gains, loaded.gains, strict=True):
        recorded = gains.provenance.get("model_sha256")
        tuned_on = _bare(recorded) if isinstance(recorded, str) else None
        if model_sha256 is not None and tuned_on is not None and tuned_on != model_sha256:
            raise ConfigError(
                f"{path}: tuned on a motor model with SHA-256 {tuned_on[:12]}..., but "
                f"{files.model} has {model_sha256[:12]}...; give the model the gains were "
                "tuned on"
            )
    gain_ids = {_bare(c) for c in loaded.gain_checksums} | set(gain_sha256)
    for path in files.metrics:
        references = metrics_references(path)
        gain_refs = [v for k, v in references.items() if k in GAIN_REFERENCE_KEYS]
        if gain_refs and files.gains and not any(_bare(v) in gain_ids for v in gain_refs):
            raise ConfigError(
                f"{path}: simulated with gain file {_bare(gain_refs[0])[:12]}..., which is none "
                f"of the gain files given ({', '.join(files.gains)}); rerun 'mrba-tune simulate "
                "--gains' with the gain file you report on, or give the gain file it used"
            )
        if files.gains and not gain_refs:
            notes.append(
                f"{path} does not record which gain file it was simulated with, so its numbers "
                f"could not be checked against {', '.join(files.gains)}."
            )
        model_ref = references.get("model_sha256")
        if model_ref is not None and model_sha256 is not None and _bare(model_ref) != model_sha256:
            raise ConfigError(
                f"{path}: simulated with a motor model with SHA-256 {_bare(model_ref)[:12]}..., "
                f"but {files.model} has {model_sha256[:12]}...; give the model it was simulated "
                "with"
            )
    for path, series in zip(files.simulations, loaded.simulations, strict=True):
        _check_series(path, series, files, loaded, model_sha256, gain_ids)
    if loaded.tuning is not None:
        for path, gains in zip(files.gains, loaded.gains, strict=True):
            from mrba_tune.control.kinds import controller_kind

            label = controller_kind(gains.controller, str(path)).tuned_label
            _check_tuned_gains(files.tuning or "", path, loaded.tuning.gains.get(label), gains)
    return notes


def _check_series(
    path: str,
    series: Any,
    files: ResultFiles,
    loaded: LoadedResults,
    model_sha256: str | None,
    gain_ids: set[str],
) -> None:
    """A simulation series file against the model, the gain files and the metrics files."""
    from mrba_tune.sim.metrics import run_metrics

    recorded = series_references(path)
    model_ref = recorded.get("model_sha256")
    if model_ref is not None and model_sha256 is not None and _bare(model_ref) != model_sha256:
        raise ConfigError(
            f"{path}: simulated with a motor model with SHA-256 {_bare(model_ref)[:12]}..., but "
            f"{files.model} has {model_sha256[:12]}...; give the model it was simulated with"
        )
    gain_refs = [v for k, v in recorded.items() if k in GAIN_REFERENCE_KEYS]
    if gain_refs and files.gains and not any(_bare(v) in gain_ids for v in gain_refs):
        raise ConfigError(
            f"{path}: simulated with gain file {_bare(gain_refs[0])[:12]}..., which is none of "
            f"the gain files given ({', '.join(files.gains)})"
        )
    if not files.metrics:
        return
    runs = (*series.results, *series.comparison)
    figures_only = is_figure_series(path)
    for metrics_path, metrics in zip(files.metrics, loaded.metrics, strict=True):
        recorded_runs = {
            (r.trajectory, r.controller): r for r in (*metrics.runs, *metrics.comparison_runs)
        }
        if set(recorded_runs) != {(r.trajectory, r.controller) for r in runs}:
            continue  # metrics of other runs: described separately
        if figures_only:
            continue  # decimated: the same runs, the numbers are the metrics file's
        for run in runs:
            mine, theirs = run_metrics(run), recorded_runs[(run.trajectory, run.controller)]
            for key in _COMPARED_METRICS:
                a, b = getattr(mine, key), getattr(theirs, key)
                same = (a is None and b is None) or (
                    a is not None
                    and b is not None
                    and math.isclose(a, b, rel_tol=METRICS_MATCH_RELATIVE_TOLERANCE)
                )
                if not same:
                    raise ConfigError(
                        f"{metrics_path}: {run.controller} on '{run.trajectory}' has {key} = {b} "
                        f"but the runs in {path} give {a}; the metrics are not from these runs"
                    )


def series_references(path: PathLike) -> dict[str, str]:
    """The model and gain-file references recorded in a simulation series file."""
    recorded = _read_series_json(Path(path)).get("provenance") or {}
    keys = (*GAIN_REFERENCE_KEYS, *MODEL_REFERENCE_KEYS)
    return {k: str(recorded[k]) for k in keys if isinstance(recorded.get(k), str)}


def _gain_values(gains: Any) -> dict[str, float]:
    """Natural gain values of a gain set under the names a tuning JSON uses."""
    from mrba_tune.tuner.tuning import natural_gains

    return natural_gains(gains)


def _check_tuned_gains(
    tuning_path: str, gains_path: str, tuned: Mapping[str, Any] | None, gains: Any
) -> None:
    if not tuned:
        raise ConfigError(
            f"{tuning_path}: has no tuned '{gains.controller}' gains to compare with {gains_path}"
        )
    for name, value in _gain_values(gains).items():
        if name not in tuned or not isinstance(tuned[name], (int, float)):
            continue
        reference = float(tuned[name])
        if not math.isclose(value, reference, rel_tol=GAIN_MATCH_RELATIVE_TOLERANCE):
            raise ConfigError(
                f"{gains_path}: {name} = {value:.6g} but the tuning result {tuning_path} found "
                f"{name} = {reference:.6g}; the gain file is not from this tuning run"
            )


# ------------------------------------------------------------------------------------------------
# Sections built from result objects
# ------------------------------------------------------------------------------------------------


def _cm(value: Any) -> str:
    return "n/a" if value is None else f"{float(value):.2f}"


#: Columns of Table 1, the same layout as :mod:`mrba_tune.report.simulation`'s (paper layout).
TABLE_1_HEADER = (
    "",
    "PID |e_x| [cm]",
    "PID |e_y| [cm]",
    "proposed |e_x| [cm]",
    "proposed |e_y| [cm]",
    "reduction e_x",
    "reduction e_y",
    "paper |e_x| PID / proposed",
    "paper |e_y| PID / proposed",
)


def metrics_section(report: Report, metrics: Any, source: str) -> None:
    """Table 1 (``table_id="table-1"``) and the per-run table (``"metrics-runs"``).

    ``metrics`` is a :class:`~mrba_tune.sim.metrics.MetricsReport`; ``source`` names its file.
    Its own provenance (simulation settings) is listed under the tables.
    """
    report.table(
        TABLE_1_HEADER,
        table_1_rows(metrics.summary),
        caption=f"Table 1 (paper layout) from {source}: pooled over all samples after the walking "
        "onset of every trajectory; reductions are 100 (PID - proposed) / PID as in the paper. "
        "The paper's numbers come from its own, unpublished recordings and robot. Runs: "
        + "; ".join(
            f"{controller}: {status_counts(summary)}"
            for controller, summary in sorted(metrics.summary.items())
        )
        + ".",
        table_id=TABLE_1_ID,
    )
    run_header = [
        "trajectory",
        "controller",
        "status",
        "duration [s]",
        "path [m]",
        "mean |e_x| [cm]",
        "mean |e_y| [cm]",
        "max |e_x| [cm]",
        "max |e_y| [cm]",
        "RMS error [cm]",
        "voltage at battery [%]",
        "speed limit [%]",
        "arm limit events",
    ]
    run_rows = [
        [
            run.trajectory,
            run.controller,
            _status_cell(run),
            f"{run.duration_s:.2f}",
            f"{run.human_path_m:.2f}",
            _cm(run.mean_abs_ex_cm),
            _cm(run.mean_abs_ey_cm),
            _cm(run.max_abs_ex_cm),
            _cm(run.max_abs_ey_cm),
            _cm(run.rms_error_cm),
            _fraction_percent(run.voltage_saturation_fraction),
            _fraction_percent(run.limit_active_fraction),
            str(run.travel_limit_events),
        ]
        for run in (*metrics.runs, *metrics.comparison_runs)
    ]
    report.table(
        run_header,
        run_rows,
        caption=f"Per-run metrics from {source}.",
        table_id=METRICS_RUNS_ID,
    )
    baseline = metrics.provenance.get("pid_baseline")
    if isinstance(baseline, dict):
        from mrba_tune.report.simulation import pid_baseline_text, pid_tuned_on_rows

        text, css = pid_baseline_text(baseline)
        report.paragraph(f"{text} (From {source}.)", css)
        rows = pid_tuned_on_rows(baseline)
        if rows:
            report.table(
                ["walk reported", "PID tuned on", "kp [1/s]", "ki [1/s^2]", "held out"],
                rows,
                caption=f"The PID baseline of each walk in {source} and the walks it was tuned on.",
            )
    recorded = getattr(metrics, "provenance", None) or {}
    settings = [
        f"{key}: {recorded[key]}"
        for key in (
            "command",
            "controller",
            "gains",
            "comparison",
            "delay_samples",
            "ideal_sensors",
            "toolkit_version",
        )
        if key in recorded
    ]
    if settings:
        report.paragraph(f"Recorded in {source}:")
        report.bullets(settings)
    if any(not run.stable for run in (*metrics.runs, *metrics.comparison_runs)):
        report.paragraph(
            "Some runs went unstable and stopped early; their errors up to the stop are in the "
            "pooled numbers.",
            "fail",
        )
    saturated = [
        run for run in (*metrics.runs, *metrics.comparison_runs) if run.status == "saturated"
    ]
    if saturated:
        report.paragraph(
            "Saturated runs (the voltage at the battery or the speed limit binding for more than "
            "the saturation budget of their samples: dragged by the drive's limits, not "
            "followed; their errors are in the pooled numbers): "
            + "; ".join(
                f"{run.controller} on {run.trajectory} (voltage "
                f"{_fraction_percent(run.voltage_saturation_fraction)} %, speed limit "
                f"{_fraction_percent(run.limit_active_fraction)} %)"
                for run in saturated
            )
            + ".",
            "fail",
        )


def status_counts(summary: Mapping[str, Any]) -> str:
    """:func:`mrba_tune.sim.metrics.status_counts` (imported when needed)."""
    from mrba_tune.sim.metrics import status_counts as counts

    return counts(dict(summary))


def _fraction_percent(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f}"


def _status_cell(run: Any) -> str:
    """A run's status for a table: ``kept``, ``SATURATED`` or ``stopped (reason)``."""
    if run.status == "stopped":
        return f"stopped ({run.stop_reason})"
    return "SATURATED" if run.status == "saturated" else str(run.status)


def gains_section(
    report: Report, paths: Sequence[str], gains: Sequence[Any], checksums: Sequence[str]
) -> None:
    """One table of every gain file: controller, gains, observer, limits, safety, checksum."""
    from mrba_tune.report.document import Cell
    from mrba_tune.report.provenance import short_hash

    rows: list[list[Any]] = []
    for path, gain_set, checksum in zip(paths, gains, checksums, strict=True):
        pid = gain_set.pid

        def listed(values: Sequence[float]) -> str:
            return "[" + ", ".join(f"{v:.6g}" for v in values) + "]"

        values = (
            f"kp {listed(pid.kp)}, ki {listed(pid.ki)}, kd {listed(pid.kd)}"
            if gain_set.controller == "pid" and pid is not None
            else f"K {listed(gain_set.k)}, Q {listed(gain_set.q)}, R {listed(gain_set.r)}"
        )
        safety = gain_set.safety
        verdict = "FORCED" if safety.forced else ("passed" if safety.passed else "failed")
        rows.append(
            [
                path,
                gain_set.controller,
                f"{gain_set.sample_rate_hz:g}",
                values,
                f"{gain_set.observer_form} {listed(gain_set.beta)}",
                verdict,
                Cell(short_hash(checksum), title=checksum, css_class="hash"),
            ]
        )
    report.table(
        ["gain file", "controller", "rate [Hz]", "gains", "observer", "safety check", "checksum"],
        rows,
        caption="Gain files described by this report (checksum over the file's canonical "
        "content, as the robot checks it).",
        table_id=GAINS_TABLE_ID,
    )
    for path, gain_set in zip(paths, gains, strict=True):
        if gain_set.safety.forced:
            report.paragraph(
                f"{path}: these gains FAILED the safety check and were written with --force "
                f"(reason: {gain_set.safety.reason}). Do not run them with a person attached "
                "unless you have checked them yourself.",
                "fail",
            )


# ------------------------------------------------------------------------------------------------
# Stage and study reports
# ------------------------------------------------------------------------------------------------


def _validation_part(loaded: LoadedResults) -> Report:
    from mrba_tune.report.identification import validation_report

    part = Report("Validation")
    for path, result in zip(loaded.files.validation, loaded.validation, strict=True):
        stage = validation_report(result, loaded.model, loaded.files.model)
        part.heading(f"Validation: {loaded.name(path)}")
        if not result.traces:
            part.paragraph(
                f"{loaded.name(path)} holds no time series, so the measured-vs-estimated "
                "figures (Fig. 4) are not drawn; write it with 'mrba-tune validate --traces' to "
                "include them.",
                "warn",
            )
        # The model's parameters have their own section in the composed report.
        part.extend(stage, demote=1, skip_sections=("Provenance", "Model parameters"))
    return part


def _model_part(loaded: LoadedResults) -> Report:
    """Parameters with standard errors and 95% intervals, fit, correlations: from the model file."""
    part = Report("Motor model")
    model = loaded.model
    part.heading("Motor model")
    part.paragraph(
        f"{loaded.name(loaded.files.model or '')}: structure {model.structure}, sample rate "
        f"{model.sample_rate_hz:g} Hz, channels {', '.join(model.channel_names)}."
    )
    rows = []
    for channel, entry in model.channels.items():
        for name, p in entry.parameters.items():
            if p.fixed:
                stderr, interval = "fixed", ""
            else:
                half = Z_95 * p.stderr
                stderr, interval = (
                    f"{p.stderr:.3g}",
                    f"[{p.value - half:.6g}, {p.value + half:.6g}]",
                )
            rows.append([channel, name, f"{p.value:.6g}", stderr, interval, p.unit])
    part.table(
        ["channel", "parameter", "value", "stderr", "95% interval", "unit"],
        rows,
        caption="Identified wheel-motor parameters; 95% interval = value +/- 1.96 stderr "
        "(Gauss-Newton; optimistic when the residuals are coloured).",
        table_id="model-parameters",
    )
    fit_rows = [
        [channel, *(_fit_cell(entry.fit.get(key)) for key in _FIT_KEYS)]
        for channel, entry in model.channels.items()
        if entry.fit
    ]
    if fit_rows:
        part.table(
            [
                "channel",
                "fit % (estimation logs, free run)",
                f"RMSE [{_speed_unit(loaded)}]",
                "samples",
            ],
            fit_rows,
            caption="Fit recorded in the model file (on its own estimation logs).",
            table_id="model-fit",
        )
    for channel, entry in model.channels.items():
        if not entry.covariance_names:
            continue
        deviations = [
            math.sqrt(max(entry.covariance[k][k], 0.0)) for k in range(len(entry.covariance))
        ]
        part.table(
            ["", *entry.covariance_names],
            [
                [
                    name,
                    *(
                        _correlation(entry.covariance[i][j], deviations[i], deviations[j])
                        for j in range(len(entry.covariance_names))
                    ),
                ]
                for i, name in enumerate(entry.covariance_names)
            ],
            caption=f"Correlation of the free parameters of channel {channel}.",
            table_id=f"model-correlation-{channel}",
        )
    return part


Z_95 = 1.959963984540054
_FIT_KEYS = ("fit_percent", "rmse", "samples")


def _fit_cell(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return "n/a"
    if isinstance(value, int):
        return str(value)
    return f"{float(value):.4g}" if isinstance(value, float) else str(value)


def _correlation(covariance: float, sigma_a: float, sigma_b: float) -> str:
    if sigma_a <= 0 or sigma_b <= 0:
        return "n/a"
    return f"{covariance / (sigma_a * sigma_b):+.3f}"


def _logs_part(loaded: LoadedResults) -> Report:
    """The drive data: one row and one figure (speed above, voltage below) per log."""
    import numpy as np

    part = Report("Drive logs")
    part.heading("Drive logs")
    rows = []
    for path, log in zip(loaded.files.logs, loaded.logs, strict=True):
        speed = log.speed_rad_s()
        rows.append(
            [
                loaded.name(path),
                ", ".join(log.channel_names),
                str(log.samples),
                f"{log.sample_rate_hz:.4g}",
                f"{float(log.time_s[-1] - log.time_s[0]):.2f}",
                log.source_kind,
                f"[{float(np.min(log.voltage_V)):.3g}, {float(np.max(log.voltage_V)):.3g}]",
                f"[{float(np.min(speed)):.3g}, {float(np.max(speed)):.3g}]",
            ]
        )
    part.table(
        [
            "log",
            "channels",
            "samples",
            "rate [Hz]",
            "duration [s]",
            "measured",
            "voltage range [V]",
            f"speed range [{_speed_unit(loaded)}]",
        ],
        rows,
        caption="Drive logs read for this report (excitation: the voltage and speed ranges).",
        table_id="drive-logs",
    )
    for k, (path, log) in enumerate(zip(loaded.files.logs, loaded.logs, strict=True)):
        for warning in log.warnings:
            part.paragraph(f"{loaded.name(path)}: {warning}", "warn")
        part.figure(
            _log_figure(log, _speed_label(loaded)),
            caption=f"{loaded.name(path)}: measured wheel speed (above) and applied voltage "
            "(below).",
            figure_id=f"drive-log-{k + 1}",
        )
    return part


MAX_PLOT_POINTS = 4000


def _speed_unit(loaded: LoadedResults) -> str:
    """The model's speed unit (rad/s; m/s for a linear axis); rad/s without a model."""
    from mrba_tune.report.identification import speed_unit

    return speed_unit(getattr(loaded.model, "axis", "rotary"))


def _speed_label(loaded: LoadedResults) -> str:
    from mrba_tune.ident.motor_model import SIGNAL_UNITS

    axis = getattr(loaded.model, "axis", "rotary")
    return SIGNAL_UNITS.get(axis, SIGNAL_UNITS["rotary"])["speed_label"]


def _log_figure(log: Any, speed_label: str = "Wheel speed [rad/s]") -> Any:
    from matplotlib.figure import Figure

    step = max(1, -(-log.samples // MAX_PLOT_POINTS))  # ceil: at most MAX_PLOT_POINTS a line
    time_s = log.time_s[::step]
    speed = log.speed_rad_s()[::step]
    voltage = log.voltage_V[::step]
    from mrba_tune.report.figures import FIGURE_WIDTH_IN

    fig = Figure(figsize=(FIGURE_WIDTH_IN, 4.2), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    for index, name in enumerate(log.channel_names):
        top.plot(time_s, speed[:, index], lw=0.8, label=name)
        bottom.plot(time_s, voltage[:, index], lw=0.8, label=name)
    top.set_ylabel(speed_label)
    bottom.set_ylabel("Voltage [V]")
    bottom.set_xlabel("Time [s]")
    for axis in (top, bottom):
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8, loc="upper right")
    return fig


def _simulation_part(loaded: LoadedResults) -> Report:
    """Per series file the simulation report (Fig. 5, Fig. 6, Table 1, ...); per metrics file
    that no series file reproduces, Table 1 and the run table."""
    from mrba_tune.report.simulation import simulation_report

    part = Report("Closed-loop simulation")
    covered: set[tuple[tuple[str, str], ...]] = set()
    for path, series in zip(loaded.files.simulations, loaded.simulations, strict=True):
        part.heading(f"Closed-loop simulation: {loaded.name(path)}")
        part.extend(simulation_report(series), demote=1, skip_sections=("Provenance",))
        covered.add(
            tuple(
                sorted((r.trajectory, r.controller) for r in (*series.results, *series.comparison))
            )
        )
    for path, metrics in zip(loaded.files.metrics, loaded.metrics, strict=True):
        runs = tuple(
            sorted((r.trajectory, r.controller) for r in (*metrics.runs, *metrics.comparison_runs))
        )
        if runs in covered:
            continue  # checked equal to a series file above: its tables are already shown
        part.heading(f"Closed-loop metrics: {loaded.name(path)}")
        metrics_section(part, metrics, loaded.name(path))
    return part


# ------------------------------------------------------------------------------------------------
# The simulation series file: the time series behind a metrics file, so Fig. 5 and Fig. 6 can be
# redrawn without simulating again
# ------------------------------------------------------------------------------------------------


#: The series a figure-only series file keeps (the others are written empty).
FIGURE_SERIES = (
    "time_s",
    "human_pose_world",
    "robot_pose_world",
    "error_m",
    "voltage_V",
    "voltage_saturated",
    "d_hat_m_s",
    "disturbance_m_s",
)
#: Samples a run keeps at most in a figure-only series file.
FIGURE_SERIES_MAX_SAMPLES = 4000
#: Significant digits of the numbers of a figure-only series file.
FIGURE_SERIES_DIGITS = 7


def _figure_run(run: dict[str, Any], step: int) -> dict[str, Any]:
    """One run's dict with the figure series decimated and rounded, the others empty."""
    from mrba_tune.sim.closed_loop import SERIES

    def rounded(value: Any) -> Any:
        if isinstance(value, list):
            return [rounded(v) for v in value]
        if isinstance(value, float):
            return float(f"{value:.{FIGURE_SERIES_DIGITS}g}")
        return value

    out = dict(run)
    for name in SERIES:
        out[name] = rounded(run[name][::step]) if name in FIGURE_SERIES else []
    return out


def write_simulation_series(
    path: PathLike,
    study: Any,
    provenance: Mapping[str, Any] | None = None,
    figures_only: bool = False,
) -> None:
    """Write a :class:`~mrba_tune.sim.closed_loop.SimulationStudy` as a series file (JSON).

    Schema :data:`SIMULATION_SCHEMA`; full gain sets (not a summary), every time series of
    every run at full precision. With ``figures_only`` only :data:`FIGURE_SERIES` are kept,
    every run decimated to at most :data:`FIGURE_SERIES_MAX_SAMPLES` samples and rounded to
    :data:`FIGURE_SERIES_DIGITS` digits (a file of a few MB for a whole study; the report then
    takes the metrics from the metrics file and checks only that it names the same runs). A
    name ending in ``.json.gz`` is gzip-compressed (with a zero timestamp, so the bytes are
    reproducible). ``provenance`` should hold ``model_sha256`` and ``gains_sha256`` as the
    metrics file's does, so the report can check them.
    """
    import gzip
    import json

    from mrba_tune.fileio import write_bytes_atomic

    baseline = study.baseline
    runs = [r.to_dict() for r in (*study.results, *study.comparison)]
    strides = [1] * len(runs)
    if figures_only:
        strides = [max(1, -(-len(r["time_s"]) // FIGURE_SERIES_MAX_SAMPLES)) for r in runs]
        runs = [_figure_run(r, step) for r, step in zip(runs, strides, strict=True)]
    chosen = len(study.results)
    payload = {
        "schema": SIMULATION_SCHEMA,
        "controller": study.controller,
        "gains": study.gains.to_dict(),
        "gains_source": study.gains_source,
        "results": runs[:chosen],
        "comparison_gains": None
        if study.comparison_gains is None
        else study.comparison_gains.to_dict(),
        "comparison_source": study.comparison_source,
        "comparison": runs[chosen:],
        "baseline": None
        if baseline is None
        else {k: v for k, v in baseline.items() if k != "candidates"},
        "delay_samples": study.delay_samples,
        "ideal_sensors": study.ideal_sensors,
        "battery_voltage_V": study.battery_voltage_V,
        "start": study.start,
        "observer_input": study.observer_input,
        "provenance": dict(provenance or {}),
    }
    if figures_only:
        payload["figure_series"] = {"series": list(FIGURE_SERIES), "strides": strides}
    text = json.dumps(payload, sort_keys=True, allow_nan=False, separators=(",", ":")) + "\n"
    data = text.encode("utf-8")
    if str(path).endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    write_bytes_atomic(path, data)


def is_figure_series(path: PathLike) -> bool:
    """True for a figure-only series file (decimated; its metrics are not recomputable)."""
    return "figure_series" in _read_series_json(Path(path))


def _read_series_json(path: Path) -> dict[str, Any]:
    import gzip
    import json

    try:
        raw = path.read_bytes()
        if path.name.endswith(".gz"):
            raw = gzip.decompress(raw)
        data = json.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError, ValueError, EOFError) as error:
        raise ConfigError(f"{path}: cannot read the simulation series ({error})") from None
    if not isinstance(data, dict) or data.get("schema") != SIMULATION_SCHEMA:
        raise ConfigError(f"{path}: expected schema {SIMULATION_SCHEMA!r}")
    return data


def read_simulation_series(path: PathLike) -> Any:
    """Read a series file back into a :class:`~mrba_tune.sim.closed_loop.SimulationStudy`."""
    from mrba_tune.control.gains import GainSet
    from mrba_tune.sim.closed_loop import SimulationResult, SimulationStudy

    where = str(path)
    data = _read_series_json(Path(path))
    try:
        comparison_gains = data.get("comparison_gains")
        return SimulationStudy(
            controller=str(data["controller"]),
            gains=GainSet.from_dict(data["gains"], f"{where}: gains"),
            gains_source=str(data["gains_source"]),
            results=tuple(SimulationResult.from_dict(r) for r in data["results"]),
            comparison_gains=None
            if comparison_gains is None
            else GainSet.from_dict(comparison_gains, f"{where}: comparison_gains"),
            comparison_source=str(data["comparison_source"]),
            comparison=tuple(SimulationResult.from_dict(r) for r in data["comparison"]),
            baseline=data.get("baseline"),
            delay_samples=int(data["delay_samples"]),
            ideal_sensors=bool(data["ideal_sensors"]),
            battery_voltage_V=float(data["battery_voltage_V"]),
            start=str(data.get("start", "rest")),
            observer_input=str(data.get("observer_input", "command")),
        )
    except ConfigError as error:
        raise ConfigError(f"{where}: {error}") from None
    except (KeyError, TypeError, ValueError) as error:
        raise ConfigError(f"{where}: malformed simulation series ({error!r})") from None


def _tuning_part(loaded: LoadedResults) -> Report:
    from mrba_tune.report.tuning import tuning_report

    part = Report("Tuning")
    part.heading(f"Tuning: {loaded.name(loaded.files.tuning or '')}")
    part.extend(
        tuning_report(loaded.tuning, loaded.tuning_extra), demote=1, skip_sections=("Provenance",)
    )
    return part


def _gains_part(loaded: LoadedResults) -> Report:
    part = Report("Gain files")
    part.heading("Gain files")
    names = [loaded.name(p) for p in loaded.files.gains]
    gains_section(part, names, loaded.gains, loaded.gain_checksums)
    return part


def resolve_kind(files: ResultFiles, kind: str = "auto") -> str:
    """The report kind ``auto`` stands for: the one stage the files make, else ``study``."""
    if kind != "auto":
        if kind not in KINDS:
            raise ConfigError(f"unknown report kind '{kind}'; choose one of {list(KINDS)}")
        return kind
    stages = [
        name
        for name, present in (
            ("validation", bool(files.validation)),
            ("simulation", bool(files.metrics or files.simulations)),
            ("tuning", files.tuning is not None),
        )
        if present
    ]
    if len(stages) > 1 or files.study is not None:
        return "study"
    if stages:
        return stages[0]
    if files.model is not None:
        return "identification"
    if files.gains:
        return "gains"
    raise ConfigError(
        "no result files given; give model, validation, metrics, tuning or gain files"
    )


def compose_report(
    loaded: LoadedResults,
    kind: str = "auto",
    command: str | Sequence[str] | None = None,
    title: str | None = None,
    base: PathLike | None = None,
) -> Report:
    """The report of ``kind`` from loaded, checked results (see :data:`KINDS`).

    ``auto`` gives the one stage report the files make, or the study report when they span
    several stages. Paths are shown relative to ``base`` (the folder the report goes to).
    """
    import dataclasses

    from mrba_tune.report.provenance import add_provenance

    if base is not None:
        loaded = dataclasses.replace(loaded, base=str(base))
    files = loaded.files
    kind = resolve_kind(files, kind)
    needs = {
        "identification": ("model", files.model is not None),
        "validation": ("validation JSON", bool(files.validation)),
        "simulation": (
            "metrics JSON or simulation series",
            bool(files.metrics or files.simulations),
        ),
        "tuning": ("tuning JSON", files.tuning is not None),
        "gains": ("gain file", bool(files.gains)),
    }
    if kind in needs and not needs[kind][1]:
        raise ConfigError(f"a {kind} report needs a {needs[kind][0]} among the result files")
    titles = {
        "identification": "Wheel-motor model",
        "validation": "Wheel-motor validation",
        "simulation": "Closed-loop simulation",
        "tuning": "MRBA gain tuning",
        "gains": "Gain files",
        "study": "MRBA study report",
    }
    if kind == "study":
        return study_report(loaded, command, title or titles[kind])
    report = Report(title or titles[kind])
    parts: list[Report] = []
    if kind in ("study", "identification", "validation") and loaded.model is not None:
        parts.append(_model_part(loaded))
    if kind in ("study", "identification", "validation") and files.logs:
        parts.append(_logs_part(loaded))
    if kind in ("study", "validation") and files.validation:
        parts.append(_validation_part(loaded))
    if kind in ("study", "simulation") and (files.metrics or files.simulations):
        parts.append(_simulation_part(loaded))
    if kind in ("study", "tuning") and files.tuning is not None:
        parts.append(_tuning_part(loaded))
    if files.gains:
        parts.append(_gains_part(loaded))
    if kind == "study":
        report.heading("Summary")
        findings = _study_summary(loaded)
        report.bullets([text for text, css in findings if not css])
        failures = [text for text, css in findings if css]
        if failures:
            report.bullets(failures, "fail")
    for part in parts:
        report.extend(part)
    add_provenance(
        report,
        command=command,
        inputs=files.roles(),
        study=files.study,
        notes=[_relative_note(n, loaded) for n in loaded.notes],
        base=loaded.base,
    )
    return report


def _study_summary(loaded: LoadedResults) -> list[tuple[str, str]]:
    """(statement, css class) per finding, for the summary list of the study report."""
    lines: list[tuple[str, str]] = []
    if loaded.model is not None:
        lines.append(
            (
                f"Motor model {loaded.name(loaded.files.model or '')}: "
                f"{loaded.model.structure}, channels "
                f"{', '.join(loaded.model.channel_names)}.",
                "",
            )
        )
    for path, result in zip(loaded.files.validation, loaded.validation, strict=True):
        verdict = "all residual tests pass" if result.passed else "some residual tests FAIL"
        lines.append(
            (f"Validation {loaded.name(path)}: {verdict}.", "" if result.passed else "fail")
        )
    for path, metrics in zip(loaded.files.metrics, loaded.metrics, strict=True):
        for controller, summary in sorted(metrics.summary.items()):
            stable = bool(summary.get("all_stable"))
            kept = summary.get("kept_runs", summary.get("runs")) == summary.get("runs")
            lines.append(
                (
                    f"Closed loop {loaded.name(path)}, {controller}: {status_counts(summary)}, "
                    f"mean |e_x| {_cm(summary.get('mean_abs_ex_cm'))} cm, mean |e_y| "
                    f"{_cm(summary.get('mean_abs_ey_cm'))} cm.",
                    "" if stable and kept else "fail",
                )
            )
    if loaded.tuning is not None:
        lines.append(
            (f"Tuning {loaded.name(loaded.files.tuning or '')}: {loaded.tuning.status}.", "")
        )
    for path, gains in zip(loaded.files.gains, loaded.gains, strict=True):
        if gains.safety.forced:
            verdict, css = "FORCED past a failed safety check", "fail"
        elif gains.safety.passed:
            verdict, css = "safety check passed", ""
        else:
            verdict, css = "safety check failed", "fail"
        lines.append((f"Gain file {loaded.name(path)} ({gains.controller}): {verdict}.", css))
    return lines


def build_study_report(
    *,
    model: PathLike,
    validation: Sequence[PathLike] = (),
    metrics: Sequence[PathLike] = (),
    simulations: Sequence[PathLike] = (),
    tuning: PathLike | None = None,
    gains: Sequence[PathLike] = (),
    logs: Sequence[PathLike] = (),
    trajectories: Sequence[PathLike] = (),
    study: PathLike | None = None,
    command: str | Sequence[str] | None = None,
    title: str | None = None,
    base: PathLike | None = None,
    conditions: PathLike | None = None,
) -> Report:
    """The whole-study report from the files each stage wrote (nothing is recomputed).

    Parameters
    ----------
    model : path
        The motor model YAML (``mrba-tune/motor-model/1``).
    validation : paths
        Validation JSON files (``mrba-tune/validation/1``).
    metrics : paths
        Metrics JSON files (``mrba-tune/metrics/1``): Table 1 and per-run metrics.
    simulations : paths
        Simulation series files (:func:`write_simulation_series`, schema
        ``mrba-tune/simulation/1``): Fig. 5, Fig. 6, observer and voltage figures; checked
        against the metrics files of the same runs.
    tuning : path, optional
        The tuning JSON (``mrba-tune/tuning/1``).
    gains : paths
        Gain files (``mrba-tune/gains/1``) the study exported.
    logs, trajectories : paths
        Drive logs and human trajectories the study read (hashed; logs are checked against
        the model's channels).
    study : path, optional
        The study file (hashed into the provenance).
    command : str or sequence, optional
        The command line; ``None`` records "(library call)". A study passes its own
        ``mrba-tune study ...`` line.
    title : str, optional
        Defaults to "MRBA study report".
    base : path, optional
        The folder the report is written to; every path is shown relative to it
        (:func:`write_study_report` passes its folder).
    conditions : path, optional
        The one-change-at-a-time table (``mrba-tune conditions --json``, schema
        ``mrba-tune/conditions/1``), shown after Table 1.

    Raises
    ------
    ConfigError
        A file is missing, malformed, or inconsistent with another (module docstring).
    """
    files = ResultFiles(
        model=str(model),
        validation=tuple(str(p) for p in validation),
        metrics=tuple(str(p) for p in metrics),
        simulations=tuple(str(p) for p in simulations),
        tuning=None if tuning is None else str(tuning),
        gains=tuple(str(p) for p in gains),
        logs=tuple(str(p) for p in logs),
        trajectories=tuple(str(p) for p in trajectories),
        study=None if study is None else str(study),
        conditions=None if conditions is None else str(conditions),
    )
    for path in (
        files.model,
        *files.validation,
        *files.metrics,
        *files.simulations,
        *files.gains,
        *files.logs,
        *files.trajectories,
        files.tuning,
        files.study,
        files.conditions,
    ):
        if path is not None and not Path(path).is_file():
            raise ConfigError(f"{path}: result file not found; run the stage that writes it")
    return compose_report(load_results(files), "study", command, title, base)


def write_study_report(directory: PathLike, stem: str = "study", **files: Any) -> tuple[Path, Path]:
    """:func:`build_study_report` with ``files``, written to ``DIR/STEM.html`` and ``.pdf``.

    Paths in the report are relative to ``directory``.
    """
    files.setdefault("base", directory)
    return build_study_report(**files).write(directory, stem)


def rebuild_report(
    paths: Sequence[PathLike],
    directory: PathLike,
    kind: str = "auto",
    study: PathLike | None = None,
    command: str | Sequence[str] | None = None,
    stem: str | None = None,
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int | None = None,
) -> tuple[Path, Path]:
    """Classify, load and check result files, then write the report (``mrba-tune report``).

    Returns the HTML and PDF paths; the file stem defaults to the report kind (``study``,
    ``validation``, ``simulation``, ...). Nothing is written when a check fails.
    """
    files = classify_result_files(paths, study)
    loaded = load_results(files, column_map=column_map, counts_per_rev=counts_per_rev)
    resolved = resolve_kind(files, kind)
    report = compose_report(loaded, resolved, command, base=directory)
    return report.write(directory, stem or resolved)


# ------------------------------------------------------------------------------------------------
# The whole-study report: the paper's figures for every log and every walk
# ------------------------------------------------------------------------------------------------


def study_report(loaded: LoadedResults, command: str | Sequence[str] | None, title: str) -> Report:
    """The report an engineer hands to a colleague (see :func:`build_study_report`).

    Sections: summary; Table 1; the motor model with its Bode plot and step response;
    the drive logs; the validation with Fig. 4, residual plots and residual tests for every
    log; Fig. 5 and Fig. 6 for every walk (every controller the series files hold for it:
    paper gains, PID baseline, tuned gains); the tuning (sweeps, Pareto front, robustness
    map); the closed-loop pole map of the study's gains; the gain files; provenance.
    """
    from mrba_tune.report.provenance import add_provenance

    report = Report(title)
    report.heading("Summary")
    findings = _study_summary(loaded)
    report.bullets([text for text, css in findings if not css])
    failures = [text for text, css in findings if css]
    if failures:
        report.bullets(failures, "fail")
    report.bullets(_coverage(loaded))
    if loaded.metrics:
        report.heading("Table 1: tracking errors after the walking onset")
        for path, metrics in zip(loaded.files.metrics, loaded.metrics, strict=True):
            report.heading(f"Closed-loop metrics: {loaded.name(path)}", 3)
            metrics_section(report, metrics, loaded.name(path))
    if loaded.files.conditions is not None:
        _conditions_section(report, loaded)
    if loaded.model is not None:
        report.extend(_model_part(loaded))
        _model_response_section(report, loaded)
    if loaded.files.logs:
        report.extend(_logs_part(loaded))
    if loaded.validation:
        _study_validation(report, loaded)
    _study_walks(report, loaded)
    if loaded.tuning is not None:
        _study_tuning(report, loaded)
    _pole_map_section(report, loaded)
    if loaded.files.gains:
        report.extend(_gains_part(loaded))
    add_provenance(
        report,
        command=command,
        inputs=loaded.files.roles(),
        study=loaded.files.study,
        notes=[_relative_note(n, loaded) for n in loaded.notes],
        base=loaded.base,
    )
    return report


def _conditions_section(report: Report, loaded: LoadedResults) -> None:
    """The paper's conditions, then one change at a time (mrba-tune conditions)."""
    from mrba_tune.fileio import read_json
    from mrba_tune.sim.conditions import TABLE_HEADER, table_cells

    path = loaded.files.conditions
    assert path is not None  # checked by the caller
    data = read_json(path)
    if not isinstance(data, dict) or data.get("schema") != "mrba-tune/conditions/1":
        raise ConfigError(f"{path}: not a conditions table (schema mrba-tune/conditions/1)")
    report.heading("The paper's conditions, then one change at a time")
    report.paragraph(
        "The paper's gains and a PID under the paper's conditions (drive 'paper': a near-ideal "
        "velocity-controlled base without a voltage limit; the LESO fed the v the law computed; "
        "no delay; the robot at rest behind a person who steps in place), then under each of "
        "the toolkit's assumptions alone, then two rows with two changes. 'stopped': the "
        "controller stopped the base (d_hat at its clamp for 0.5 s, in a controlled stop whose "
        "errors are measured to rest) or the person left the arm's reach (errors up to then "
        "are not comparable); 'limit active': share of the samples after onset in which a speed "
        f"limit scaled the command. PID: {data.get('pid_source', 'see the file')}. "
        f"From {loaded.name(path)}."
    )
    report.table(list(TABLE_HEADER), table_cells(data["rows"], str(data.get("pid_label", "PID"))))


def _coverage(loaded: LoadedResults) -> list[str]:
    """What the figures cover, and what they leave out (said, not hidden)."""
    lines = []
    traces = sum(len(v.traces) for v in loaded.validation)
    logs = len({c.log for v in loaded.validation for c in v.channels})
    if loaded.validation:
        if traces >= logs:
            lines.append(f"Fig. 4 is drawn for every validation log ({logs}).")
        else:
            lines.append(
                f"Fig. 4 is drawn for {traces} of {logs} validation logs: the validation JSON "
                "holds no time series for the others (write it with 'mrba-tune validate "
                "--traces')."
            )
    walks = _walk_names(loaded)
    with_series = [w for w in walks if _runs_of_walk(loaded, w)]
    if walks:
        if len(with_series) == len(walks):
            lines.append(f"Fig. 5 and Fig. 6 are drawn for every walk ({len(walks)}).")
        else:
            missing = [w for w in walks if w not in with_series]
            lines.append(
                f"Fig. 5 and Fig. 6 are drawn for {len(with_series)} of {len(walks)} walks; "
                f"no time series were given for {', '.join(missing)} (write them with "
                "'mrba-tune simulate --series FILE.json.gz' and pass the file to the report)."
            )
    return lines


def _model_response_section(report: Report, loaded: LoadedResults) -> None:
    from mrba_tune.report.figures import bode_step_figure, linear_wheels

    try:
        wheels = linear_wheels(loaded.model)
    except ValueError as error:
        report.paragraph(f"No Bode plot or step response: {error}.", "warn")
        return
    report.heading("Frequency and step response of the identified wheels", 3)
    rows = [
        [
            w.channel,
            f"{w.dc_gain:.5g}",
            f"{w.time_constant_s:.5g}",
            f"{1.0 / w.time_constant_s:.5g}",
        ]
        for w in wheels
    ]
    unit = wheels[0].speed_unit
    report.table(
        [
            "channel",
            f"steady-state gain k_u / b [{unit} per V]",
            "time constant J / b [s]",
            "corner frequency b / J [rad/s]",
        ],
        rows,
        caption="The linearised wheel speed / voltage = k_u / (J s + b) of each channel.",
        table_id="model-linear",
    )
    report.figure(
        bode_step_figure(wheels),
        caption="Bode plot (magnitude, phase) and 1 V step response of the linearised wheel "
        "k_u / (J s + b), computed with python-control from the identified parameters. "
        "Coulomb friction and the torque offset are constant away from zero speed and drop out "
        "of the linearisation (near zero speed the real wheel is slower to start). Bands: "
        "2.5-97.5 % over parameter draws from the identification covariance.",
        figure_id="model-bode-step",
    )


def _fit_caption(result: Any, log: str) -> str:
    parts = []
    for c in result.channels:
        if c.log != log:
            continue
        parts.append(
            f"{c.channel} {c.fit_percent_free_run:.2f} % free run, "
            f"{c.fit_percent_k_step:.2f} % {c.horizon_samples}-step ahead"
        )
    return "; ".join(parts)


def _study_validation(report: Report, loaded: LoadedResults) -> None:
    from mrba_tune.report.figures import fig4_figure, residual_figure
    from mrba_tune.report.identification import (
        correlation_figure,
        validation_header,
        validation_rows,
    )

    report.heading("Validation on held-out logs (Fig. 4)")
    figure = 0
    for path, result in zip(loaded.files.validation, loaded.validation, strict=True):
        verdict = "all residual tests pass" if result.passed else "some residual tests FAIL"
        report.paragraph(
            f"{loaded.name(path)}: {result.structure} model, {verdict}.",
            "pass" if result.passed else "fail",
        )
        for note in result.notes:
            report.paragraph(_relative_note(note, loaded))
        report.table(
            validation_header(_speed_unit(loaded)),
            [[loaded.name(row[0]), *row[1:]] for row in validation_rows(result)],
            caption="Fit % = 100 (1 - ||y - y_hat|| / ||y - mean(y)||) of the wheel speed "
            "(free run: initial state estimated, parameters fixed; k-step: restarted from the "
            "measured speed k samples earlier).",
            table_id="validation-fit",
        )
        if not result.traces:
            report.paragraph(
                f"{loaded.name(path)} holds no time series, so Fig. 4 and the residual plots "
                "are not drawn; write it with 'mrba-tune validate --traces'.",
                "warn",
            )
        for trace in result.traces:
            figure += 1
            name = loaded.name(trace.log)
            report.heading(f"Log {name}", 3)
            report.figure(
                fig4_figure(trace, name),
                caption=f"Fig. 4: {name}: measured and estimated wheel speed (free-run "
                "simulation on the measured voltage, initial state estimated) above, estimated "
                "- measured speed in the middle (its own scale), input voltage below. Fit: "
                f"{_fit_caption(result, trace.log)}.",
                figure_id=f"fig4-{figure}",
            )
            if trace.residual is not None:
                unit = trace.residual_output or "model output"
                residual, label = trace.residual, f"the {unit} residual the tests ran on"
            else:
                unit = f"speed [{_speed_unit(loaded)}]"
                residual = trace.simulated_speed_rad_s - trace.measured_speed_rad_s
                label = "estimated - measured speed (the JSON does not record the tested residual)"
            bare_unit = unit.split("[")[-1].rstrip("]") if "[" in unit else unit
            report.figure(
                residual_figure(trace.time_s, residual, trace.channel_names, bare_unit),
                caption=f"{name}: residual over time (left) and its histogram against the normal "
                f"density of the same mean and standard deviation (right); {label}.",
                figure_id=f"residual-{figure}",
            )
        for channel in result.channels:
            report.figure(
                correlation_figure(channel),
                caption=f"{loaded.name(channel.log)}, {channel.channel}: residual autocorrelation "
                "and residual-voltage cross-correlation against their 99 % bands (+/- "
                f"{channel.whiteness.band:.3g}); residual of the {channel.residual_output}.",
            )


def _relative_note(note: str, loaded: LoadedResults) -> str:
    """A note with every absolute path of the result files and logs made relative."""
    from mrba_tune.report.provenance import display_path

    paths = {c.log for v in loaded.validation for c in v.channels}
    paths |= {p for ps in loaded.files.roles().values() for p in ps}
    for path in sorted(paths, key=len, reverse=True):  # longest first: no partial replacement
        if os.path.isabs(path):
            note = note.replace(path, display_path(path, loaded.base))
    return note


def _series_label(series: Any, gains: Any, source: str, loaded: LoadedResults) -> str:
    """A short label for the controller of a run: paper gains, PID baseline, tuned gains."""
    from mrba_tune.control.gains import paper_gains

    values = _gain_values(gains)
    if gains.controller == "pid":
        if "baseline" in source.lower():
            return "PID baseline"
        if any(_same_values(values, _gain_values(g)) for g in loaded.gains):
            return "tuned PID"
        return "PID"
    if _same_values(values, _gain_values(paper_gains())):
        return "paper gains"
    if any(_same_values(values, _gain_values(g)) for g in loaded.gains):
        return "tuned gains"
    return "proposed"


def _same_values(a: Mapping[str, float], b: Mapping[str, float]) -> bool:
    keys = set(a) & set(b)
    return bool(keys) and all(math.isclose(a[k], b[k], rel_tol=1e-9) for k in keys)


def _labelled_runs(loaded: LoadedResults) -> list[tuple[str, Any]]:
    """(label, SimulationResult) of every run of every series file, labels unique per walk."""
    out = []
    for series in loaded.simulations:
        chosen = _series_label(series, series.gains, series.gains_source, loaded)
        out += [(chosen, r) for r in series.results]
        if series.comparison and series.comparison_gains is not None:
            other = _series_label(series, series.comparison_gains, series.comparison_source, loaded)
            out += [(other, r) for r in series.comparison]
    return out


def _walk_names(loaded: LoadedResults) -> list[str]:
    names: list[str] = []
    for metrics in loaded.metrics:
        for run in (*metrics.runs, *metrics.comparison_runs):
            if run.trajectory not in names:
                names.append(run.trajectory)
    for _, run in _labelled_runs(loaded):
        if run.trajectory not in names:
            names.append(run.trajectory)
    return names


_LABEL_ORDER = ("paper gains", "PID baseline", "tuned gains", "tuned PID", "proposed", "PID")


def _run_status_note(run: Any) -> str:
    """``, stopped (reason)`` or ``, SATURATED (voltage x %, speed limit y %)`` of a run
    against the default saturation budget; nothing for a kept run."""
    if not run.stable:
        return f", UNSTABLE: stopped ({run.stop_reason})"
    from mrba_tune.sim.metrics import STATUS_SATURATED, run_metrics

    metrics = run_metrics(run)
    if metrics.status != STATUS_SATURATED:
        return ""
    voltage = _fraction_percent(metrics.voltage_saturation_fraction)
    limit = _fraction_percent(metrics.limit_active_fraction)
    return f", SATURATED (voltage at the battery {voltage} %, speed limit {limit} % of the samples)"


def _runs_of_walk(loaded: LoadedResults, walk: str) -> list[tuple[str, Any]]:
    runs: dict[str, Any] = {}
    for label, run in _labelled_runs(loaded):
        if run.trajectory == walk and run.time_s.size and label not in runs:
            runs[label] = run
    order = {label: k for k, label in enumerate(_LABEL_ORDER)}
    return sorted(runs.items(), key=lambda item: order.get(item[0], len(order)))


def _study_walks(report: Report, loaded: LoadedResults) -> None:
    from mrba_tune.report.figures import RunTrace, fig5_figure, fig6_figure

    walks = _walk_names(loaded)
    if not walks:
        return
    report.heading("Closed loop on every walk (Fig. 5, Fig. 6)")
    report.paragraph(
        "For each walk: Fig. 5, the human's pelvis and the robot in the world frame, and "
        "Fig. 6, the tracking errors e_x and e_y over time, for every controller simulated on "
        "that walk (paper gains and the PID baseline on every walk; the tuned gains on the "
        "held-out walks). Errors are the true relative pose minus the set-point."
    )
    missing = []
    for index, walk in enumerate(walks, start=1):
        runs = _runs_of_walk(loaded, walk)
        if not runs:
            missing.append(walk)
            continue
        traces = [RunTrace.from_result(label, run) for label, run in runs]
        report.heading(f"Walk {index}: {walk}", 3)
        stats = "; ".join(
            f"{label}: max |e_x| {100 * float(abs(run.error_m[:, 0]).max()):.1f} cm, "
            f"max |e_y| {100 * float(abs(run.error_m[:, 1]).max()):.1f} cm" + _run_status_note(run)
            for label, run in runs
        )
        report.figure(
            fig5_figure(traces),
            caption=f"Fig. 5: walk {walk}: the human (pelvis) and the robot of each controller "
            "in the world frame (upper: the whole walk at equal scale; lower: zooms at equal "
            f"scale around the walking onset and around the largest error of the {runs[0][0]}, "
            "grey lines join the human and that robot every 0.25 s).",
            figure_id=f"fig5-{walk}",
        )
        report.figure(
            fig6_figure(traces),
            caption=f"Fig. 6: walk {walk}: tracking errors e_x (upper) and e_y (lower); the "
            f"dashed line is the walking onset. Whole run, onset included ({stats}); Table 1 "
            "counts only the samples after the onset.",
            figure_id=f"fig6-{walk}",
        )
    if missing:
        report.paragraph(
            f"Fig. 5 and Fig. 6 are not drawn for {len(missing)} walk(s) without time series: "
            f"{', '.join(missing)}; write the series with 'mrba-tune simulate --series'.",
            "warn",
        )


def _study_tuning(report: Report, loaded: LoadedResults) -> None:
    from mrba_tune.report.tuning import tuning_report

    report.heading(f"Tuning: {loaded.name(loaded.files.tuning or '')}")
    report.extend(
        tuning_report(loaded.tuning, loaded.tuning_extra), demote=1, skip_sections=("Provenance",)
    )


def _pole_map_section(report: Report, loaded: LoadedResults) -> None:
    from mrba_tune.control.stability import closed_loop_poles
    from mrba_tune.report.figures import pole_map_figure

    entries: list[tuple[str, Any]] = []
    seen: list[dict[str, float]] = []
    sets = [
        (_series_label(s, s.gains, s.gains_source, loaded), s.gains) for s in loaded.simulations
    ]
    sets += [("tuned PID" if g.controller == "pid" else "tuned gains", g) for g in loaded.gains]
    rows = []
    for label, gains in sets:
        values = _gain_values(gains)
        if any(_same_values(values, other) for other in seen):
            continue
        seen.append(values)
        delay = int(gains.safety.delay_samples) if gains.safety is not None else 0
        poles = closed_loop_poles(gains, delay)
        entries.append((label, poles))
        radius = float(max(abs(poles)))
        rows.append(
            [label, gains.controller, str(delay), f"{radius:.5f}", "yes" if radius < 1.0 else "NO"]
        )
    if not entries:
        return
    report.heading("Closed-loop poles")
    report.table(
        ["gains", "controller", "delay [samples]", "spectral radius", "stable"],
        rows,
        caption="Linearised closed loop of each gain set (mrba_tune.control.stability, "
        "ideal actuator, "
        "the delay of the gain file's safety check), both axes.",
        table_id="pole-radii",
    )
    report.figure(
        pole_map_figure(entries),
        caption="Closed-loop z-plane poles of the study's gain sets (ideal actuator, the delay "
        "of each gain file's safety check): the loop is stable when every pole lies inside the "
        "unit circle. Right: zoom near z = 1, where the slow modes are.",
        figure_id="pole-map",
    )
