"""The whole report: logs in, report.html + figures/*.png + summary.json + CSV tables out.

A pure function of the logs: inputs are read in a fixed order, nothing of the run of the report
(clock, host, output directory) goes into what it writes, so the same logs regenerate the same
files byte for byte.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from rig.errors import RigError
from rig.report import figures as figs
from rig.report import html, summary
from rig.report.collect import InputFailure, describe_failure, expand_inputs, file_sha256, iter_logs
from rig.report.metrics import TestResult, analyse_log
from rig.report.pairing import find_pairs
from rig.report.paper import comparison
from rig.report.twin import TwinTrace, twin_figure, twin_summary

FIGURE_DIR = "figures"
PAPER_CAMPAIGN = "paper"  # procedures/paper/campaign.toml: its logs get the paper comparison


class ReportError(RigError, OSError):
    """The report could not be written (output directory not writable)."""


@dataclass(frozen=True)
class ReportOutcome:
    """What was written and what could not be reported."""

    out_dir: Path
    tests: tuple[TestResult, ...]
    failures: tuple[InputFailure, ...]
    files: tuple[Path, ...]

    @property
    def ok(self) -> bool:
        return not self.failures


def _generator() -> str:
    from rig.logs.provenance import software

    return f"rig {software()['software_version']}"


def slug_for(path: Path, taken: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9._-]+", "-", path.stem).strip("-.") or "log"
    slug, n = base, 2
    while slug in taken:
        slug, n = f"{base}-{n}", n + 1
    taken.add(slug)
    return slug


def build_report(
    inputs: Sequence[str | Path],
    out_dir: str | Path,
    *,
    title: str = "Test report",
    progress: Callable[[str], None] | None = None,
    paper: bool | None = None,
    pdf: bool = False,
    time_zone: str | None = None,
    twin: Mapping[str, TwinTrace] | None = None,
) -> ReportOutcome:
    """Report every log named or found under ``inputs`` into ``out_dir``. The paper comparison goes in
    when ``paper`` is True, or (None) when any log is of the paper's campaign; ``pdf`` adds report.pdf;
    ``time_zone`` shows every local time in that zone instead of each log's recorded one; ``twin``
    (by log path, as given) draws each test beside the digital twin's traces (rig.report.twin)."""
    say = progress or (lambda _m: None)
    out = Path(out_dir)
    files, failures = expand_inputs(inputs)
    tests: list[TestResult] = []
    statuses: dict[str, str] = {f.path: "failed" for f in failures}
    taken: set[str] = set()
    for path, log, failure in iter_logs(files):
        if failure is not None:
            failures.append(failure)
            statuses[str(path)] = "failed"
            continue
        say(f"reading {path}")
        try:
            with log:

                def rows_done(done: int, total: int, name: str = path.name) -> None:
                    say(f"reading {name}: {100.0 * done / max(total, 1):3.0f} %")

                result = analyse_log(log, path, file_sha256(path), slug_for(path, taken), progress=rows_done)
                complete = log.complete
            tests.append(result)
            statuses[str(path)] = "reported" if complete else "reported (incomplete)"
        except Exception as exc:  # noqa: BLE001 - a log that fails mid-read is named; the others still go in
            failures.append(InputFailure(str(path), describe_failure(path, exc)))
            statuses[str(path)] = "failed"
    pairs, unpaired = find_pairs(tests)
    with_paper = any(t.info.get("campaign") == PAPER_CAMPAIGN for t in tests) if paper is None else paper
    paper_rows = comparison(tests, pairs) if with_paper else []
    data = summary.summary(
        tests, failures, sorted(statuses.items()), pairs, unpaired, paper_rows, _generator(), time_zone
    )
    data["report"]["paper_comparison"] = with_paper
    twins = {str(Path(k)): v for k, v in (twin or {}).items()}
    for t, td in zip(tests, data["tests"], strict=True):
        trace = twins.get(str(t.path))
        if trace is not None:
            td["twin"] = twin_summary(trace, [sr.span for sr in t.spans])

    say("drawing figures")
    test_figs = {t.slug: figs.figures_for_test(t) for t in tests}
    for t in tests:
        trace = twins.get(str(t.path))
        if trace is not None:
            test_figs[t.slug].append(twin_figure(t.slug, t.name, trace))
    pair_figs = [
        ff
        for i, p in enumerate(pairs, 1)
        for ff in (figs.pair_figure(p, i), figs.overlay_figure(p, i))
        if ff is not None
    ]
    flow = figs.flow_figure(tests, paper=with_paper)
    page = html.page(data, test_figs, pair_figs, flow, title=title)

    written: list[Path] = []
    try:
        (out / FIGURE_DIR).mkdir(parents=True, exist_ok=True)
        all_figs = [ff for fl in test_figs.values() for ff in fl] + pair_figs + ([flow] if flow else [])
        for ff in all_figs:
            p = out / FIGURE_DIR / ff.name
            p.write_bytes(ff.png)
            written.append(p)
        for name, text in (
            [("summary.json", summary.to_json(data))]
            + [(n, fn(data)) for n, fn in summary.CSV_FILES.items()]
            + [("report.html", page)]
        ):
            p = out / name
            p.write_text(text, encoding="utf-8", newline="\n")
            written.append(p)
        if pdf:
            from rig.report.pdf import write_pdf

            say("writing the PDF")
            p = out / "report.pdf"
            write_pdf(p, data, test_figs, pair_figs, flow, title=title)
            written.append(p)
    except OSError as exc:
        raise ReportError(f"{out}: cannot write the report: {exc}") from exc
    return ReportOutcome(out, tuple(tests), tuple(failures), tuple(written))
