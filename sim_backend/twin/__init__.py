"""The batched digital twin: many closed loops at once, sweeps over its parameters, fits to logs.

batch (TwinBatch, the compiled kernel), program (procedures as per-cycle setpoints), figures (the
report's per-segment figures of a case), sweep (grids and Monte Carlo draws, local or on Dask),
fit (twin parameters identified from a measured log), replay (a log's setpoints through the twin).
docs/twin.md is the guide.
"""
