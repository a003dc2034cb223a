"""`run_dataset`: a spec through `execute` into a run folder, with the report files every run folder gets.

Every run folder holds, besides the frames: `per_frame.csv` (dataset order), `failures.csv`
(frame, stage, reason), `summary.json` (results and provenance: depthkit version, resolved
pipeline, dataset, protocol, sampling, backend and jobs, failed frames), `pipeline.yaml`
(the resolved pipeline, runnable with `depthkit run`), `timings.json` (every second: wall,
CPU, start-up, per frame and stage, peak RSS per worker) and `manifest.json` (written last).
A fresh or resumed folder that `--on-error stop` stopped holds them too, for the frames that ran
(its manifest says `"complete": false`, so `--resume` continues it).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

from depthkit.errors import DataError
from depthkit.io.atomic import write_json
from depthkit.io.manifest import TIMINGS, input_entries
from depthkit.io.namefold import check_frame_names
from depthkit.runner.folder import RunFolder, check_report_names
from depthkit.runner.run import FrameFailed, RunReport, execute, frame_dir
from depthkit.runner.spec import RunSpec
from depthkit.runner.worker import WORK_DIR
from depthkit.signals import check, handle_signals

Reporter = Callable[[Path | None, RunReport, dict[str, Any]], dict[str, Any]]


def provenance(spec: RunSpec, report: RunReport) -> dict[str, Any]:
    """Where the results came from (the head of summary.json)."""
    from depthkit import __version__

    ds = spec.dataset
    ex = report.execution
    return {
        "depthkit": __version__,
        "command": spec.task,
        "dataset": {"path": str(getattr(ds, "root", "")), "kind": getattr(ds, "kind", None),
                    "protocol": getattr(ds, "protocol", None), "frames": len(ds), **getattr(ds, "meta", {})},
        "pipeline": spec.pipeline,
        "sampling": spec.sampling,
        "backend": ex.get("backend"),
        "jobs": ex.get("jobs"),
    }


def write_common(folder: Path, spec: RunSpec, report: RunReport, rows: list[dict[str, Any]] | None = None,
                 fields: list[str] | None = None) -> None:
    """failures.csv, pipeline.yaml and timings.json (and per_frame.csv when `rows` are given)."""
    import yaml

    from depthkit.evaluation import write_csv

    write_csv(folder / "failures.csv", ["frame", "stage", "reason"],
              [{"frame": o.name, "stage": o.stage, "reason": o.reason} for o in report.failed])
    from depthkit.io.atomic import write_text_atomic

    write_text_atomic(folder / "pipeline.yaml", "# resolved pipeline (every parameter, defaults included)\n"
                      + yaml.safe_dump({"stages": spec.pipeline}, sort_keys=False))
    if rows is not None and fields is not None:
        write_csv(folder / "per_frame.csv", fields, rows)
    write_json(folder / TIMINGS, report.execution)


def first_file(dataset: Any, index: int) -> str:
    """The first file frame `index` of `dataset` is read from, for a message (else "frame INDEX")."""
    files = dataset.files(index) if hasattr(dataset, "files") else []
    return str(files[0]) if files else f"frame {index}"


def run_config(spec: RunSpec) -> dict[str, Any]:
    return {**spec.frame_config(), "dataset": str(getattr(spec.dataset, "root", "")), "frames": spec.names}


def run_dataset(spec: RunSpec, reporter: Reporter, out_dir: str | Path | None = None, backend: str = "local",
                jobs: int | str = 1, ray_address: str | None = None, on_error: str = "skip", resume: bool = False,
                overwrite: bool = False, protected: Sequence[str | Path] = (), progress: bool = True,
                label: str = "run", write_from: str = "workers",
                frame_timeout: float | None = None) -> tuple[dict[str, Any], RunReport]:
    """Run `spec` (into `out_dir` when given) and write the report; returns `(summary, report)`.

    `reporter(folder, report, provenance)` builds the summary and writes the task's own files.
    An error, Ctrl-C or SIGTERM: a staged rerun's staging is removed (the old folder stays as it
    was); a fresh or resumed folder keeps its finished frames, marked partial, for `--resume`.
    The exception then carries `note` (what was kept) for the one-line message.
    """
    from depthkit.io.paths import path_list
    from depthkit.runner.local import parse_jobs
    from depthkit.runner.run import check_backend, check_folder_flags, check_frame_timeout, check_options

    check_options(on_error, write_from)  # all before anything is written to out_dir
    check_folder_flags(resume, overwrite)
    protected = path_list(protected, "protected")
    jobs = parse_jobs(jobs)
    check_backend(backend, ray_address)
    check_frame_timeout(frame_timeout, backend)
    if out_dir is None:
        report = execute(spec, None, backend=backend, jobs=jobs, ray_address=ray_address, on_error=on_error,
                         progress=progress, label=label, write_from=write_from, frame_timeout=frame_timeout)
        return reporter(None, report, provenance(spec, report)), report
    check_frame_names(spec.names, out_dir, lambda i: first_file(spec.dataset, i))  # before anything is written
    if spec.task == "batch":  # its frame folders sit beside the run's own files
        check_report_names(spec.names, lambda i: first_file(spec.dataset, i))
    root = getattr(spec.dataset, "root", None)
    from depthkit.datasets.base import protected_inputs

    files, trees = protected_inputs(spec.dataset, out_dir)
    folder = RunFolder(out_dir, spec.task, resume=resume, overwrite=overwrite,
                       protected_files=[*protected, *files, *spec.stage_inputs()],
                       protected_trees=([root] if root else []) + trees)
    config = run_config(spec)
    inputs = input_entries([Path(root) / "intrinsics.json"]) if root else {}
    with handle_signals():
        try:
            folder.open(config, inputs)
            try:
                report = execute(spec, folder, backend=backend, jobs=jobs, ray_address=ray_address, on_error=on_error,
                                 progress=progress, label=label, write_from=write_from, frame_timeout=frame_timeout)
            except FrameFailed as err:
                if folder.mode in ("fresh", "resume") and err.report is not None:
                    write_stopped(folder, spec, err.report, reporter, config, inputs)
                raise
            folder.check_in_place([frame_dir(spec.task, o.name) for o in report.ok])
            summary = reporter(folder.work, report, provenance(spec, report))
            write_common(folder.work, spec, report)
            check()
            folder.finish(config, inputs, [frame_dir(spec.task, o.name) for o in report.ok])
        except BaseException as err:
            clearer = folder.explain(err)
            folder.abort()
            # a dynamic attribute, read with getattr(err, "note", ...) where the error is reported
            (clearer or err).note = _kept(folder, out_dir)  # type: ignore[attr-defined]
            if clearer is not None:
                raise clearer from None
            raise
    return summary, report


def write_stopped(folder: RunFolder, spec: RunSpec, report: RunReport, reporter: Reporter, config: dict[str, Any],
                  inputs: dict[str, Any]) -> None:
    """`--on-error stop` in a fresh or resumed folder: the report files of the frames that ran, and a manifest
    that lists them and says `"complete": false` (so `--resume` continues and a rerun may replace it)."""
    from depthkit.io.manifest import write_run_manifest

    prov = provenance(spec, report)
    try:
        reporter(folder.work, report, prov)
    except DataError:  # nothing finished to summarise (evaluate): say what ran and what failed
        # `frames` counts the frames scored, as in every other evaluate summary.json (it said all of them, none scored)
        write_json(folder.work / "summary.json", {**prov, "frames": 0, "completed": 0,
                                                  "failed": [o.name for o in report.failed],
                                                  "not_run": [n for n in spec.names
                                                              if n not in {o.name for o in report.outcomes}],
                                                  "metrics": None,
                                                  "timings": TIMINGS})
    write_common(folder.work, spec, report)
    write_run_manifest(folder.work, spec.task, inputs, config, [frame_dir(spec.task, o.name) for o in report.ok],
                       complete=False, skip_dirs=[WORK_DIR])


def _kept(folder: RunFolder, out_dir: str | Path) -> str:
    if folder.mode == "done":
        return f"the run had finished: {out_dir} holds its results"
    if folder.mode == "staged":
        return f"{out_dir} was left as it was"
    if folder.mode in ("fresh", "resume"):
        return f"the finished frames stay in {out_dir} (marked partial); rerun with --resume to continue"
    if folder.mode == "lost":
        return f"what is at {out_dir} now was left as it is"
    return "nothing was written" if folder.mode != "nothing" else f"nothing was written to {out_dir}"


def batch_reporter(spec: RunSpec) -> Reporter:
    """Batch: per_frame.csv (frame, samples, objects, final metrics when ground truth exists) and summary.json."""
    from depthkit.evaluation import samples_used
    from depthkit.metrics import METRIC_NAMES, mean_metrics

    def report(folder: Path | None, rep: RunReport, prov: dict[str, Any]) -> dict[str, Any]:
        rows = cast("list[dict[str, Any]]", [o.record for o in rep.ok])  # every completed frame has its record
        measured = [r for r in rows if all(k in r for k in METRIC_NAMES)]
        ran = {o.name for o in rep.outcomes}
        # `metrics` is the mean over the `measured` frames: a completed frame without valid ground truth has no
        # metrics, and is named in `not_measured` rather than left out of the mean unsaid
        summary = {**prov, "frames": len(spec.names), "completed": len(rows), "failed": [o.name for o in rep.failed],
                   "not_run": [n for n in spec.names if n not in ran], "meshes": spec.meshes,
                   "simplify": spec.simplify, "samples_used": samples_used(rows),
                   "metrics": mean_metrics(measured) if measured else None,
                   "measured": len(measured),
                   "not_measured": [r["frame"] for r in rows if not all(k in r for k in METRIC_NAMES)],
                   "timings": "timings.json", "per_frame": rows}
        if folder is not None:
            from depthkit.evaluation import write_csv

            write_csv(folder / "per_frame.csv", ["frame", "samples", "objects", *METRIC_NAMES, "gt_pixels"], rows)
            write_json(folder / "summary.json", summary)
        return summary

    return report


def available_fields(pipeline: Any, dataset: Any) -> tuple[str, ...]:
    """The fields the dataset's frames give (judged from the first frame), checked against the pipeline.

    A pipeline whose stages need a field the frames lack, or whose own files (a checkpoint, a label-name file:
    `Plugin.check_files`) are bad, fails here, in one line, before any work.
    """
    from depthkit.datasets.base import first_sample
    from depthkit.plugin import plugin_code

    have = {"rgb", "sparse", "intrinsics", "gt"}
    if getattr(first_sample(dataset), "gt_labels", None) is not None:
        have.add("gt_labels")
    for plugin in pipeline.validate(have):
        with plugin_code(type(plugin), "check_files"):
            plugin.check_files()
    return tuple(sorted(have))


def run_batch(pipeline: Any, dataset: Any, sampling: dict[str, Any] | None, out_dir: str | Path, meshes: bool = True,
              simplify: dict[str, Any] | None = None, outputs: dict[str, Any] | None = None,
              **run: Any) -> tuple[dict[str, Any], RunReport]:
    """Every frame's outputs into `out_dir/<frame>/` plus the run's report files; returns `(summary, report)`.

    `outputs`: the extra `write_outputs` keywords (depth_png_scale, color_max, point_clouds).
    `run` takes `run_dataset`'s options (backend, jobs, ray_address, on_error, resume, overwrite,
    protected, progress, write_from, frame_timeout).
    """
    if len(dataset) == 0:
        raise DataError("batch: the dataset holds no frames")
    spec = RunSpec(dataset, pipeline.resolved_data(), sampling or {}, available=available_fields(pipeline, dataset),
                   task="batch", meshes=meshes, simplify=simplify, outputs=dict(outputs or {}))
    return run_dataset(spec, batch_reporter(spec), out_dir=out_dir, label="batch", **run)
