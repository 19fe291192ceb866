"""Offline reports from test logs: a pure function of the logs (``rig report``, docs/reports.md).

collect.py      find and open the logs; bad inputs become named failures
spans.py        where each segment ran, its kind and parameters (events, procedure)
survey.py       a first pass when the events do not say: running cycles, decimated commands
detect.py       segments recognised from the signals, as a last resort
accumulators.py streaming pieces: min/max envelopes, cycle averages, moments, bounded buffers
feed.py         pull-style chunked analyses (rig.analysis.sine_fit_chunks) fed by push
analyses.py     per-segment analyses: statistics, sine amplitudes, ramp, sweep, acceptance
metrics.py      one log: segments, the single pass, per-test figures
pairing.py      tests with and without speed compensation: reduction, residual, stiffness
paper.py        the campaign beside the paper's section 6 values
figures.py      matplotlib (Agg) figures, every axis with its unit
summary.py      summary.json and the CSV tables, deterministic
html.py         one self-contained HTML file
build.py        the whole report: build_report(inputs, out_dir)
"""
