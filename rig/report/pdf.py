"""report.pdf: the report paged for print, through fpdf2 (pure Python; the font is matplotlib's DejaVu Sans).

A4 portrait; every page has a header with the report's title and the test its content belongs
to, and a footer with the page number. A heading never ends a page (it moves to the next one
with the content it heads), a figure is never split (it goes whole on the next page, shrunk to
the page only when taller than one), tables repeat their heading row on each page. Like the HTML,
the PDF is a pure function of the logs: its creation date is the last run's end, not the clock.
"""

from __future__ import annotations

import datetime as dt
import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
from fpdf import FPDF
from fpdf.fonts import FontFace

from rig.report import labels
from rig.report.figures import FigureFile
from rig.report.html import BANNER_TEXT, META_LABELS, TRANSDUCER_COLUMNS, fmt, verdict_counts

FONT_DIR = Path(matplotlib.get_data_path()) / "fonts" / "ttf"
FONT = "DejaVu"
MARGIN_MM = 15.0
HEADING_KEEP_MM = 45.0  # a heading needs this much room below it, else it starts the next page
BANNER_FILL = {"pass": (227, 245, 225), "fail": (253, 226, 225)}
BANNER_TEXT_RGB = {"pass": (27, 94, 32), "fail": (183, 28, 28)}
EPOCH = dt.datetime(2000, 1, 1, tzinfo=dt.UTC)


class ReportPDF(FPDF):
    """Pages with the report title and current test in the header, the page number in the footer."""

    def __init__(self, title: str) -> None:
        super().__init__(orientation="P", unit="mm", format="A4")
        self.report_title = title
        self.section = ""  # the test (or part) the page's content belongs to
        self.add_font(FONT, "", str(FONT_DIR / "DejaVuSans.ttf"))
        self.add_font(FONT, "B", str(FONT_DIR / "DejaVuSans-Bold.ttf"))
        self.set_margins(MARGIN_MM, MARGIN_MM + 5.0, MARGIN_MM)
        self.set_auto_page_break(True, margin=MARGIN_MM + 3.0)
        self.alias_nb_pages()

    def header(self) -> None:
        self.set_font(FONT, "", 8)
        self.set_text_color(90, 90, 90)
        self.set_xy(MARGIN_MM, 8.0)
        self.cell(self.epw / 2, 5, self.report_title, align="L")
        self.cell(self.epw / 2, 5, self.section, align="R")
        self.set_draw_color(180, 180, 180)
        self.line(MARGIN_MM, 13.5, self.w - MARGIN_MM, 13.5)
        self.set_text_color(0, 0, 0)
        self.set_xy(MARGIN_MM, MARGIN_MM + 5.0)

    def footer(self) -> None:
        self.set_y(-12.0)
        self.set_font(FONT, "", 8)
        self.set_text_color(90, 90, 90)
        self.cell(0, 5, f"{self.section}    page {self.page_no()} of {{nb}}", align="C")
        self.set_text_color(0, 0, 0)

    # --- flow helpers ------------------------------------------------------------------------------------
    def room(self) -> float:
        return self.page_break_trigger - self.get_y()

    def heading(self, text: str, size: float = 13.0) -> None:
        """A heading kept with what follows it: it moves to a new page when little room is left."""
        if self.room() < HEADING_KEEP_MM:
            self.add_page()
        self.ln(2.0)
        self.set_font(FONT, "B", size)
        self.multi_cell(0, size * 0.5, text, new_x="LMARGIN", new_y="NEXT")
        self.ln(1.0)
        self.set_font(FONT, "", 9)

    def para(self, text: str, size: float = 9.0) -> None:
        self.set_font(FONT, "", size)
        self.multi_cell(0, 4.5, text, new_x="LMARGIN", new_y="NEXT")
        self.ln(1.0)

    def grid(self, header: Sequence[str], rows: Sequence[Sequence[Any]], widths: Sequence[float] | None = None) -> None:
        """A table with its heading row repeated on every page it spans."""
        if not rows:
            return
        if self.room() < 20.0:
            self.add_page()
        self.set_font(FONT, "", 7.5)
        with self.table(
            col_widths=tuple(widths) if widths else None,
            headings_style=FontFace(emphasis="BOLD", fill_color=(240, 240, 240)),
            line_height=4.0,
            text_align="LEFT",
            padding=0.8,
            repeat_headings=1,
        ) as tbl:
            tbl.row([str(h) for h in header])
            for r in rows:
                tbl.row([fmt(v) if not isinstance(v, str) else v for v in r])
        self.ln(2.0)

    def figure(self, ff: FigureFile) -> None:
        """A figure whole on one page: on the next page when it does not fit here, shrunk only when
        taller than a whole page."""
        from PIL import Image

        with Image.open(io.BytesIO(ff.png)) as im:
            w_px, h_px = im.size
        w = self.epw
        h = w * h_px / w_px
        full = self.page_break_trigger - self.t_margin - 8.0
        if h > full:
            w, h = w * full / h, full
        if h + 8.0 > self.room():
            self.add_page()
        x = self.l_margin + (self.epw - w) / 2
        self.image(io.BytesIO(ff.png), x=x, y=self.get_y(), w=w, h=h)
        self.set_y(self.get_y() + h + 1.0)
        self.set_font(FONT, "", 7.5)
        self.set_text_color(85, 85, 85)
        self.multi_cell(0, 3.8, f"{ff.caption} (figures/{ff.name})", new_x="LMARGIN", new_y="NEXT")
        self.set_text_color(0, 0, 0)
        self.ln(2.0)


def _creation_date(data: Mapping[str, Any]) -> dt.datetime:
    ends = [t["run"].get("end_time_utc") or t["run"].get("start_time_utc") for t in data["tests"]]
    times = []
    for e in ends:
        try:
            times.append(dt.datetime.fromisoformat(e))
        except (TypeError, ValueError):
            continue
    return max(times) if times else EPOCH


def _banner(pdf: ReportPDF, v: Mapping[str, Any]) -> None:
    result = v["result"]
    pdf.set_fill_color(*BANNER_FILL.get(result, (236, 239, 241)))
    pdf.set_text_color(*BANNER_TEXT_RGB.get(result, (55, 71, 79)))
    pdf.set_font(FONT, "B", 14)
    text = f"{BANNER_TEXT.get(result, result)}: {verdict_counts(v)}"
    pdf.multi_cell(0, 8, text, border=1, fill=True, new_x="LMARGIN", new_y="NEXT")
    pdf.set_font(FONT, "", 9)
    for w in v["what_failed"]:
        pdf.multi_cell(0, 4.5, f"• {w}", new_x="LMARGIN", new_y="NEXT")
    pdf.set_text_color(0, 0, 0)
    pdf.ln(3.0)


def _distinct(values: Any) -> str:
    seen = list(dict.fromkeys(str(v) for v in values if v not in (None, "")))
    return "; ".join(seen) if seen else "–"


def _metadata(pdf: ReportPDF, tests: Sequence[Mapping[str, Any]]) -> None:
    md = [t["metadata"] for t in tests]
    rows = [["rig", _distinct(m["rig"] for m in md)], ["laboratory", _distinct(m["laboratory"] for m in md)]]
    rows += [[lab, _distinct(m["meta"].get(k) for m in md)] for k, lab in META_LABELS.items()]
    rows += [
        ["operator", _distinct(m["operator"] for m in md)],
        ["campaign", _distinct(m["campaign"] for m in md)],
        ["procedure", _distinct(m["procedure"] for m in md)],
        ["time zone", _distinct(f"{m['time_zone']} ({m['time_zone_source']})" for m in md)],
    ]
    pdf.heading("Test metadata")
    pdf.grid(["item", "value"], rows, (50, 130))
    transducers: dict[str, Mapping[str, Any]] = {}
    for m in md:
        for x in m["transducers"]:
            transducers.setdefault(str(x.get("name")), x)
    if transducers:
        pdf.heading("Transducers and calibration", 11)
        pdf.grid(
            [h for _, h in TRANSDUCER_COLUMNS],
            [
                [x.get(k) if x.get(k) not in ("", 0.0) else "–" for k, _ in TRANSDUCER_COLUMNS]
                for x in transducers.values()
            ],
        )
    else:
        pdf.para("No transducers listed in the rig configuration ([[site.transducer]]).")


def write_pdf(
    path: Path,
    data: Mapping[str, Any],
    test_figures: Mapping[str, Sequence[FigureFile]],
    pair_figures: Sequence[FigureFile],
    flow: FigureFile | None,
    title: str = "Test report",
) -> None:
    """The report as a paged PDF at ``path`` (see the module docstring)."""
    pdf = ReportPDF(title)
    pdf.set_title(title)
    pdf.set_creator(str(data["report"]["generator"]))
    pdf.set_creation_date(_creation_date(data))
    tests = data["tests"]
    pdf.section = "summary"
    pdf.add_page()
    pdf.set_font(FONT, "B", 18)
    pdf.multi_cell(0, 9, title, new_x="LMARGIN", new_y="NEXT")
    pdf.ln(2.0)
    _banner(pdf, data["verdict"])
    _metadata(pdf, tests)
    pdf.heading("Tests")
    pdf.grid(
        ["test", "procedure", "started", "duration (s)", "run ended", "result", "what failed"],
        [
            [
                t["run"].get("test_name") or t["slug"],
                t["run"].get("procedure_name") or "",
                t["metadata"]["start_time_local"] or "–",
                t["run"].get("duration_s"),
                t["run"].get("status") or "",
                t["result"],
                "; ".join(t["failed"]),
            ]
            for t in tests
        ],
        (30, 28, 34, 16, 18, 18, 36),
    )
    if data["pairs"]:
        pdf.heading("Speed compensation pairs")
        pdf.grid(
            [
                "case",
                "dp reduction factor",
                "residual force amplitude off (N)",
                "residual force amplitude on (N)",
                "k_art on / k",
            ],
            [
                [
                    p["case"],
                    p["figures"]["reduction_factor"],
                    p["figures"]["residual_force_off_N"],
                    p["figures"]["residual_force_on_N"],
                    p["figures"]["stiffness_ratio_on"],
                ]
                for p in data["pairs"]
            ],
        )
        for ff in pair_figures:
            pdf.figure(ff)
    if flow is not None:
        pdf.heading("Flow consumption")
        pdf.figure(flow)
    if data["report"].get("paper_comparison") and data["paper"]:
        pdf.section = "the paper's campaign"
        pdf.heading("Campaign beside the paper (section 6)")
        pdf.grid(
            ["figure", "paper", "measured", "measured / paper", "test"],
            [[r["key"], r["paper"], r["measured"], r["ratio"], r["test"] or r["note"]] for r in data["paper"]],
        )
    for t in tests:
        name = str(t["run"].get("test_name") or t["slug"])
        pdf.section = f"test {name}"
        pdf.add_page()
        pdf.heading(f"Test: {name}", 15)
        pdf.para(
            f"Result: {t['result']}"
            + (": " + "; ".join(t["failed"]) if t["failed"] else "")
            + f". Run ended {t['run'].get('status')}; started {t['metadata']['start_time_local'] or '–'}, "
            f"{fmt(t['run'].get('duration_s'))} s; procedure {t['run'].get('procedure_name')}; log {t['file']}."
        )
        rows: list[list[Any]] = []
        for s in t["segments"]:
            first = True
            for lab, value in labels.summary_rows(s):
                rows.append([f"{s['index']}: {s['name']}" if first else "", lab, value])
                first = False
        pdf.heading("Summary", 11)
        pdf.grid(["segment", "figure", "value"], rows, (55, 95, 30))
        if t["acceptance"]:
            pdf.heading("Acceptance", 11)
            pdf.grid(
                ["criterion", "segment", "peak |F - F_c| (N)", "rms F - F_c (N)", "result", "message"],
                [
                    [
                        v["criterion"],
                        v["segment"],
                        v["residual_force_N"],
                        v["rms_force_error_N"],
                        "pass" if v["passed"] else "fail",
                        v["message"],
                    ]
                    for v in t["acceptance"]
                ],
            )
        pdf.heading("Figures", 11)
        for ff in test_figures.get(t["slug"], []):
            pdf.figure(ff)
        if t["trips"]:
            pdf.heading("Trips, limits and faults", 11)
            pdf.grid(
                ["time (s)", "kind", "state", "message"],
                [[e["time_s"], e["kind"], e["state"], e["message"]] for e in t["trips"]],
                (20, 25, 25, 110),
            )
    pdf.output(str(path))
