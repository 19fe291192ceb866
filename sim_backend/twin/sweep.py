"""Run a sweep: its cases in batches on local processes or a Dask cluster, results as tables, resumable.

A batch is up to ``batch_cases`` parameter sets of one procedure; :func:`run_batch` runs it on one
TwinBatch (arming, then the procedure's program) and returns one row per case and segment: the
case (number, parameter values, seed, trip causes and envelope) and the segment's figures
(sim_backend.twin.figures). Cases listed in the spec's ``logs`` run in a batch of their own that
records every channel, and come back as rows the client writes as rig logs (nothing needs a shared
file system). Cases are independent (each arms and runs on its own clock), so a case's figures do
not depend on the batch it ran in or the machine it ran on.

Output directory: ``manifest.json`` (the sweep's identity), ``parts/batch-NNNNN.parquet`` (one per
finished batch: a rerun skips them, which is resume), ``results.parquet`` and ``results.csv`` (all
rows, in case order) and ``logs/case-NNNNNN.h5``.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from rig.analysis.oscillation import band_floor_Hz
from rig.config import RigConfig
from rig.errors import UsageError
from sim_backend.twin.batch import Recording, TwinBatch
from sim_backend.twin.caselog import LOG_CHANNELS, write_case_log
from sim_backend.twin.figures import RECORD_CHANNELS, case_figures
from sim_backend.twin.params import Parameter, with_values
from sim_backend.twin.program import Program
from sim_backend.twin.spec import SweepSpec

MANIFEST = "manifest.json"
_LOG_INDEX = {name: i for i, name in enumerate(LOG_CHANNELS)}
_FIGURE_COLUMNS = [_LOG_INDEX[c] for c in RECORD_CHANNELS]


@dataclass(frozen=True)
class BatchJob:
    """What a worker needs to run one batch (picklable: configuration, program and numbers)."""

    index: int
    base: RigConfig
    parameters: tuple[Parameter, ...]
    program: Program
    program_index: int
    cases: tuple[int, ...]
    sets: tuple[int, ...]
    values: np.ndarray  # (cases, parameters)
    seeds: tuple[int, ...]
    noise: bool
    oscillation_trip_N: float
    log_cases: tuple[int, ...] = ()
    threads: int = 1  # numba threads for the batch's parallel loop


@dataclass
class CaseLog:
    """A case's rows (LOG_CHANNELS) for its rig log, with where its program starts and how it ended."""

    rows: np.ndarray
    run_start: int
    trip_causes: list[str]
    trip_at_s: float


@dataclass
class BatchResult:
    index: int
    rows: list[dict[str, Any]]
    logs: dict[int, CaseLog] = field(default_factory=dict)
    simulated_s: float = 0.0
    wall_s: float = 0.0


def _set_threads(n: int) -> int | None:
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(max(1, min(n, int(numba.config.NUMBA_NUM_THREADS))))  # type: ignore[attr-defined]
    return before


def _case_rows(job: BatchJob, i: int, batch: TwinBatch, c: int, rec: np.ndarray) -> list[dict[str, Any]]:
    cfg = batch.configs[c]
    head: dict[str, Any] = {
        "case": job.cases[i],
        "parameter_set": job.sets[i],
        "procedure": job.program.name,
        "procedure_index": job.program_index,
        "seed": job.seeds[i],
    }
    for prm, v in zip(job.parameters, job.values[i], strict=True):
        head[prm.path] = float(v)
    causes = batch.trip_causes(c)
    head["tripped"] = bool(causes)
    head["trip_causes"] = ",".join(causes)
    head.update(batch.envelope(c))
    out = []
    figs = case_figures(rec, job.program.segments, job.program.rate_Hz, cfg.vehicle.lateral_stiffness_N_m)
    for span, f in zip(job.program.segments, figs, strict=True):
        row = dict(head)
        row.update({"segment_index": span.index, "segment_name": span.name, "segment_kind": span.kind})
        row.update(f)
        out.append(row)
    return out


def _new_batch(job: BatchJob, pick: list[int], checked: bool) -> TwinBatch:
    configs = [
        with_values(job.base, dict(zip(job.parameters, map(float, job.values[i]), strict=True)), checked=checked)
        for i in pick
    ]
    band = band_floor_Hz(job.program.max_frequency_Hz or None)
    return TwinBatch(
        configs,
        [job.seeds[i] for i in pick],
        noise=job.noise,
        oscillation_trip_N=job.oscillation_trip_N,
        band_low_Hz=band,
    )


def run_batch(job: BatchJob) -> BatchResult:
    """Run one batch (in whatever process holds it) and return its rows and logs."""
    before = _set_threads(job.threads)
    t0 = time.perf_counter()
    try:
        prog = job.program
        rows: list[dict[str, Any]] = []
        logs: dict[int, CaseLog] = {}
        plain = [i for i, c in enumerate(job.cases) if c not in job.log_cases]
        logged = [i for i, c in enumerate(job.cases) if c in job.log_cases]
        by_case: dict[int, list[dict[str, Any]]] = {}
        sim = 0.0
        if plain:
            batch = _new_batch(job, plain, checked=False)
            _, arm_cycles = batch.arm()
            rec = batch.run(prog.force_N, prog.position_m, prog.compensation, Recording(RECORD_CHANNELS))
            assert rec is not None
            for c, i in enumerate(plain):
                by_case[i] = _case_rows(job, i, batch, c, rec[c])
            sim += float(np.sum(arm_cycles) + len(plain) * prog.cycles) / prog.rate_Hz
        if logged:
            batch = _new_batch(job, logged, checked=True)  # a log records the configuration as a file would
            arm_rec, arm_cycles = batch.arm(Recording(LOG_CHANNELS))
            rec = batch.run(prog.force_N, prog.position_m, prog.compensation, Recording(LOG_CHANNELS))
            assert rec is not None and arm_rec is not None
            for c, i in enumerate(logged):
                by_case[i] = _case_rows(job, i, batch, c, rec[c][:, _FIGURE_COLUMNS])
                na = int(arm_cycles[c])
                full = np.concatenate([arm_rec[c, :na], rec[c]])
                env = batch.envelope(c)
                logs[job.cases[i]] = CaseLog(full, na, batch.trip_causes(c), env["trip_at_s"])
            sim += float(np.sum(arm_cycles) + len(logged) * prog.cycles) / prog.rate_Hz
        for i in range(len(job.cases)):
            rows.extend(by_case[i])
        return BatchResult(job.index, rows, logs, sim, time.perf_counter() - t0)
    finally:
        if before is not None:
            _set_threads(before)


def plan_batches(spec: SweepSpec, threads: int = 1) -> list[BatchJob]:
    """The sweep's batches: for each procedure, its parameter sets in groups of ``batch_cases``."""
    jobs: list[BatchJob] = []
    n_sets = spec.sets.shape[0]
    n_proc = len(spec.programs)
    params = tuple(sp.parameter for sp in spec.parameters)
    logs = set(spec.logs)
    for p, prog in enumerate(spec.programs):
        for a in range(0, n_sets, spec.batch_cases):
            sets = tuple(range(a, min(a + spec.batch_cases, n_sets)))
            cases = tuple(s * n_proc + p for s in sets)
            jobs.append(
                BatchJob(
                    index=len(jobs),
                    base=spec.base,
                    parameters=params,
                    program=prog,
                    program_index=p,
                    cases=cases,
                    sets=sets,
                    values=spec.sets[list(sets)],
                    seeds=tuple(spec.case_seed(c) for c in cases),
                    noise=spec.noise,
                    oscillation_trip_N=spec.oscillation_trip_N,
                    log_cases=tuple(c for c in cases if c in logs),
                    threads=threads,
                )
            )
    return jobs


def _part(out: Path, index: int) -> Path:
    return out / "parts" / f"batch-{index:05d}.parquet"


def _log_path(out: Path, case: int) -> Path:
    return out / "logs" / f"case-{case:06d}.h5"


def _prepare(spec: SweepSpec, out: Path, resume: bool) -> None:
    manifest = {"sweep": spec.name, "source": spec.source, "sha256": spec.sha256, "cases": spec.cases}
    path = out / MANIFEST
    if path.exists():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise UsageError(f"{path}: unreadable sweep manifest ({exc}): use another output directory") from exc
        if old.get("sha256") != spec.sha256:
            raise UsageError(
                f"{out}: holds the results of another sweep ({old.get('sweep')!r}, from {old.get('source')!r}): "
                "use another output directory"
            )
        if not resume:
            raise UsageError(f"{out}: holds this sweep's results already: resume it, or use another output directory")
    elif out.exists() and any(out.iterdir()):
        raise UsageError(f"{out}: not empty and not a sweep's output directory")
    (out / "parts").mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")


def _save(spec: SweepSpec, out: Path, job: BatchJob, result: BatchResult) -> None:
    import pandas as pd

    for case, log in result.logs.items():
        target = _log_path(out, case)
        target.parent.mkdir(parents=True, exist_ok=True)
        prm = dict(zip(job.parameters, map(float, job.values[job.cases.index(case)]), strict=True))
        write_case_log(
            target,
            log.rows,
            log.run_start,
            job.program,
            with_values(spec.base, prm, checked=True),
            seed=job.seeds[job.cases.index(case)],
            test_name=f"{spec.name} case {case}",
            parameters={p.path: v for p, v in prm.items()},
            trip_causes=log.trip_causes,
            trip_at_s=log.trip_at_s,
            notes=f"sweep {spec.name} ({spec.source}), case {case}",
            overwrite=True,
        )
    part = _part(out, job.index)
    tmp = part.with_suffix(".tmp")
    pd.DataFrame(result.rows).to_parquet(tmp, index=False)
    os.replace(tmp, part)  # a part on disk is a finished batch, whole


def _execute(jobs: list[BatchJob], workers: int, scheduler: str | None) -> Iterator[tuple[BatchJob, BatchResult]]:
    if scheduler is not None:
        yield from _dask(jobs, scheduler)
        return
    if workers <= 0:
        for job in jobs:
            yield job, run_batch(job)
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(run_batch, job): job for job in jobs}
        while futures:
            done, _ = wait(futures, return_when=FIRST_COMPLETED)
            for f in done:
                yield futures.pop(f), f.result()


def _dask(jobs: list[BatchJob], scheduler: str) -> Iterator[tuple[BatchJob, BatchResult]]:
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler.startswith("local:"):
        try:
            n = int(scheduler.split(":", 1)[1])
        except ValueError:
            n = 0
        if n < 1:
            raise UsageError(f"--scheduler {scheduler!r}: local:N needs N >= 1 workers")
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        )
        client = Client(cluster)
    elif scheduler.startswith("tcp://"):
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as exc:
            raise UsageError(f"--scheduler {scheduler}: no Dask scheduler answers there ({exc})") from exc
    else:
        raise UsageError(f"--scheduler {scheduler!r}: expected tcp://HOST:PORT or local:N")
    try:
        futures = {client.submit(run_batch, job, pure=False): job for job in jobs}
        for f in as_completed(list(futures)):
            yield futures[f], f.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@dataclass(frozen=True)
class SweepOutcome:
    cases: int
    tripped: int
    batches_run: int
    batches_resumed: int
    simulated_s: float
    wall_s: float
    results: Path


def collect(spec: SweepSpec, out: Path) -> Any:
    """All parts as one table in case order; written as results.parquet and results.csv."""
    import pandas as pd

    parts = sorted((out / "parts").glob("batch-*.parquet"))
    frame = pd.concat([pd.read_parquet(p) for p in parts], ignore_index=True) if parts else pd.DataFrame()
    if not frame.empty:
        frame = frame.sort_values(["case", "segment_index"], kind="stable").reset_index(drop=True)
    frame.to_parquet(out / "results.parquet", index=False)
    frame.to_csv(out / "results.csv", index=False)
    return frame


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> SweepOutcome:
    """Run every batch not on disk yet (``workers`` local processes, default one per core; 0: this
    process; ``scheduler``: a Dask cluster), then write the tables. ``progress(done, total)`` counts cases."""
    out = Path(out_dir)
    _prepare(spec, out, resume)
    in_process = scheduler is None and workers == 0
    threads = (os.cpu_count() or 1) if in_process else 1
    jobs = plan_batches(spec, threads=threads)
    todo = [j for j in jobs if not _part(out, j.index).exists()]
    total = spec.cases
    done = total - sum(len(j.cases) for j in todo)
    if progress:
        progress(done, total)
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    t0 = time.perf_counter()
    sim = 0.0
    for job, result in _execute(todo, min(n_workers, len(todo)) if todo else 0, scheduler):
        _save(spec, out, job, result)
        sim += result.simulated_s
        done += len(job.cases)
        if progress:
            progress(done, total)
    frame = collect(spec, out)
    tripped = int(frame.groupby("case")["tripped"].first().sum()) if not frame.empty else 0
    return SweepOutcome(
        cases=total,
        tripped=tripped,
        batches_run=len(todo),
        batches_resumed=len(jobs) - len(todo),
        simulated_s=sim,
        wall_s=time.perf_counter() - t0,
        results=out / "results.parquet",
    )
