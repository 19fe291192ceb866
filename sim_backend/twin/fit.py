"""Identify twin parameters from a measured log: replay its commands, fit its measurements.

The log's commands go through the batched twin (sim_backend.twin.replay), noise-free and with ideal
converters so that the fit sees a smooth function of the parameters, and scipy's least_squares moves
the named parameters (in log scale: each stays positive and is fitted relative to its start) to fit
the measured pressures, velocity, force and valve command. The replay carries transducer noise of
its own (one fixed draw, so the fit sees a deterministic function): noise through the force law's
dead band and the seals' friction changes what the loop does on average, which a noise-free replay
would miss. Each channel's residual is divided by
that channel's noise level, estimated from the log itself (the median absolute first difference),
so no channel dominates by its unit. The Jacobian is taken by forward differences, all of its
columns in one batch (one case per parameter, in parallel).

A parameter is reported as not identifiable, and given no number, when the log cannot tell it:
when moving it by ``PROBE`` (10 %) moves the residual by less than one noise level in all (before
the fit), or when its 95 % confidence interval after the fit is wider than +/- ``MAX_CI`` (50 %) of
its value (too weak, or tied to another parameter). Those parameters are held at their start and
the others fitted again without them. The interval's covariance has two parts: the linearised
s^2 (J^T J)^-1 (s^2 the residual variance, scaled by the residuals' correlation time), and the
spread the noise's own realisation causes (the replay's noise drawn again REALISATIONS times at
the fitted values: in a closed loop the measurement noise moves the plant, and a different draw
moves it differently). Model error a real rig adds on top is not in them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from rig.config import RigConfig
from rig.config.schema import input_fields
from rig.errors import ConfigError
from sim_backend.twin.batch import fast
from sim_backend.twin.params import Parameter, overlay_text, parameters, with_values
from sim_backend.twin.replay import LogCommands, read_commands, replay_cases

FIT_CHANNELS = ("p1", "p2", "velocity", "force", "valve_command")
PROBE = 0.10  # relative step of the identifiability probe
MAX_CI = 0.50  # a 95 % interval wider than +/- this fraction of the value: not identifiable
DIFF_STEP = 1e-3  # forward-difference step, in log scale (0.1 %)
FIT_SEED = 271828  # the replay's transducer noise: its own stream, the same for every evaluation
REALISATIONS = 8  # noise draws of the estimate's spread (fit_log's confidence intervals)
Z95 = 1.959963984540054


@dataclass(frozen=True)
class ParameterFit:
    parameter: Parameter
    start: float
    value: float | None  # None: not identifiable from this log
    ci95: tuple[float, float] | None
    note: str = ""

    @property
    def identifiable(self) -> bool:
        return self.value is not None


@dataclass(frozen=True)
class FitResult:
    log: Path
    fits: tuple[ParameterFit, ...]
    residual_rms: dict[str, float]  # per channel, SI units, at the fitted values
    residual_rms_start: dict[str, float]
    noise: dict[str, float]  # the channels' noise levels the residuals were divided by
    cost_start: float
    cost: float
    evaluations: int
    rows: int
    message: str
    fitted_config: RigConfig = field(repr=False)

    def fitted(self) -> dict[Parameter, float]:
        return {f.parameter: f.value for f in self.fits if f.value is not None}

    def overlay(self) -> str:
        """A configuration overlay setting only the fitted keys."""
        lines = [f"twin parameters fitted to {self.log} (rig twin fit)"]
        for f in self.fits:
            if f.value is None:
                lines.append(f"{f.parameter.path}: not identifiable from this log ({f.note}); not set")
            else:
                lo, hi = f.ci95 or (math.nan, math.nan)
                lines.append(f"{f.parameter.path} = {f.value:.6g} (95 % {lo:.6g} .. {hi:.6g}; start {f.start:.6g})")
        return overlay_text(self.fitted(), "\n".join(lines))


def noise_level(x: np.ndarray) -> float:
    """The white-noise level of a sampled signal: median |first difference| / (0.6745 sqrt 2)."""
    d = np.diff(x[np.isfinite(x)])
    if d.size == 0:
        return math.nan
    return float(np.median(np.abs(d - np.median(d))) / (0.6744897501960817 * math.sqrt(2.0)))


def _bounds(prm: Parameter, start: float, cfg: RigConfig) -> tuple[float, float]:
    """The key's declared range in log scale relative to ``start`` (and within a factor 10 of it); the
    I/O delay within the control period, beyond which the node holds it (sim_backend.io_node)."""
    from rig.config import SECTIONS

    md = {f.name: f.metadata for f in input_fields(SECTIONS[prm.section])}[prm.key]
    lo = md.get("lo")
    hi = md.get("hi")
    if prm.path == "simulation.command_delay_s":
        hi = 0.99 / cfg.control.rate_Hz
    lo_v = max(start / 10.0, lo * (1.0 + 1e-9) if lo is not None and lo > 0 else start / 10.0)
    hi_v = min(start * 10.0, hi if hi is not None else start * 10.0)
    return math.log(lo_v / start), math.log(hi_v / start)


class _Problem:
    """The residual of a set of parameters, replayed in batches."""

    def __init__(self, cmds: LogCommands, base: RigConfig, prms: Sequence[Parameter], starts: Sequence[float]):
        self.cmds = cmds
        self.base = base
        self.prms = list(prms)
        self.starts = np.asarray(starts, dtype=float)
        self.measured = np.stack([cmds.measured[c] for c in FIT_CHANNELS], axis=1)
        self.noise = np.array([noise_level(cmds.measured[c]) for c in FIT_CHANNELS])
        for c, s in zip(FIT_CHANNELS, self.noise, strict=True):
            if not (math.isfinite(s) and s > 0):
                raise ConfigError(f"{cmds.path}: channel {c} shows no noise to weigh its residual with (level {s!r})")
        self.use = np.isfinite(self.measured)
        self.noise_on = True
        self.evaluations = 0
        self._memo: tuple[bytes, np.ndarray, np.ndarray] | None = None

    def configs(self, thetas: np.ndarray) -> list[RigConfig]:
        out = []
        for th in thetas:
            values = {p: float(s * math.exp(t)) for p, s, t in zip(self.prms, self.starts, th, strict=True)}
            out.append(with_values(self.base, values, checked=False))
        return out

    def traces(self, thetas: np.ndarray, seeds: Sequence[int] | None = None) -> np.ndarray:
        configs = self.configs(thetas)
        seeds = [FIT_SEED] * len(configs) if seeds is None else list(seeds)
        rec, _ = replay_cases(
            self.cmds, configs, noise=self.noise_on, seeds=seeds, ideal_converters=True, channels=FIT_CHANNELS
        )
        self.evaluations += len(thetas)
        return rec

    def residuals_of(self, rec: np.ndarray) -> np.ndarray:
        r = (rec - self.measured[None]) / self.noise[None, None, :]
        r = np.where(self.use[None], r, 0.0)
        r = np.where(np.isfinite(r), r, 1e3)  # a replay that went non-finite: far off, not a crash
        return r.reshape(r.shape[0], -1)

    def residual(self, theta: np.ndarray) -> np.ndarray:
        key = theta.tobytes()
        if self._memo is not None and self._memo[0] == key:
            return self._memo[1]
        rec = self.traces(theta[None])
        r = self.residuals_of(rec)[0]
        self._memo = (key, r, rec[0])
        return r

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        r0 = self.residual(theta)
        thetas = np.repeat(theta[None], len(theta), axis=0) + DIFF_STEP * np.eye(len(theta))
        rs = self.residuals_of(self.traces(thetas))
        return ((rs - r0[None]) / DIFF_STEP).T

    def realisation_spread(self, theta: np.ndarray, jac: np.ndarray) -> np.ndarray:
        """The covariance of the estimate that the noise's own realisation causes: the residual moves
        by f(theta, A_k) - f(theta, A_0) when the replay's noise is drawn again, as it does between
        the log's noise and the replay's; each such move shifts the least-squares estimate by
        (J^T J)^-1 J^T of it (a linearised parametric bootstrap over REALISATIONS draws)."""
        r0 = self.residual(theta)
        thetas = np.repeat(theta[None], REALISATIONS, axis=0)
        rs = self.residuals_of(self.traces(thetas, [FIT_SEED + 1 + k for k in range(REALISATIONS)]))
        shifts, *_ = np.linalg.lstsq(jac, (rs - r0[None]).T, rcond=None)
        return shifts @ shifts.T / REALISATIONS

    def channel_rms(self, theta: np.ndarray) -> dict[str, float]:
        self.residual(theta)
        assert self._memo is not None
        d = self._memo[2] - self.measured
        return {c: float(np.sqrt(np.nanmean(d[:, i] ** 2))) for i, c in enumerate(FIT_CHANNELS)}


def _correlation_time(r: np.ndarray, channels: int) -> float:
    """How many samples one independent residual is worth: 1 + 2 sum of the residuals' autocorrelation
    (each channel's, over its first positive run of lags; the mean over channels). Closed-loop
    residuals are far from white: the covariance is scaled by this."""
    rs = r.reshape(-1, channels)
    taus = []
    for j in range(channels):
        x = rs[:, j] - np.mean(rs[:, j])
        n = x.size
        f = np.fft.rfft(x, 2 * n)
        ac = np.fft.irfft(f * np.conj(f))[:n]
        if ac[0] <= 0:
            continue
        rho = ac / ac[0]
        neg = np.flatnonzero(rho[1:] <= 0.0)
        m = int(neg[0]) + 1 if neg.size else n
        taus.append(1.0 + 2.0 * float(np.sum(rho[1:m])))
    return max(1.0, float(np.mean(taus))) if taus else 1.0


def _covariance(jac: np.ndarray, s2: float) -> np.ndarray:
    """s^2 (J^T J)^-1, with infinite variance for a parameter the residual does not depend on at all."""
    k = jac.shape[1]
    norms = np.linalg.norm(jac, axis=0)
    live = np.flatnonzero(norms > 0.0)
    c = np.full((k, k), math.nan)
    c[np.diag_indices(k)] = math.inf
    if live.size:
        js = jac[:, live] / norms[live]  # scaled columns: the conditioning is the parameters' ties
        try:
            inner = np.linalg.inv(js.T @ js)
        except np.linalg.LinAlgError:
            inner = np.full((live.size, live.size), math.inf)
        c[np.ix_(live, live)] = inner / np.outer(norms[live], norms[live]) * s2
    return c


def _probe(problem: _Problem) -> np.ndarray:
    """How far (in noise levels, over the whole log) a PROBE change of each parameter moves the residual."""
    k = len(problem.prms)
    theta0 = np.zeros(k)
    r0 = problem.residual(theta0)
    thetas = np.log1p(PROBE) * np.eye(k)
    rs = problem.residuals_of(problem.traces(thetas))
    return np.sqrt(np.sum((rs - r0[None]) ** 2, axis=1))


def fit_log(
    log_path: str | Path,
    names: str | Sequence[str],
    config: RigConfig | None = None,
    start: Mapping[str, float] | None = None,
    *,
    max_evaluations: int = 400,
    progress: Callable[[str], None] | None = None,
    step: str = "fast",
) -> FitResult:
    """Fit the named parameters to the log (see the module docstring). ``config`` is the twin's
    configuration before the fit (default: the log's own); ``start`` overrides start values by name;
    ``step``: "fast" replays with the batches' split period step (sim_backend.twin.batch.fast),
    "config" with the configuration's own."""
    say = progress or (lambda _m: None)
    prms = parameters(list(names) if not isinstance(names, str) else names)
    cmds = read_commands(log_path, config)
    if step not in ("fast", "config"):
        raise ConfigError(f"step = {step!r}: expected fast or config")
    base = fast(cmds.config) if step == "fast" else cmds.config
    starts: dict[Parameter, float] = {p: p.value(base) for p in prms}
    for name, v in (start or {}).items():
        match = [p for p in prms if name in (p.name, p.path)]
        if not match:
            raise ConfigError(
                f"start {name} = {v!r}: not one of the fitted parameters ({', '.join(p.name for p in prms)})"
            )
        starts[match[0]] = float(v)
    for p, v in starts.items():
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"start {p.name} = {v!r}: a fitted parameter must start at a value > 0")
    base = with_values(base, starts, checked=False)
    say(f"replaying {cmds.cycles} cycles of {cmds.path.name} for {len(prms)} parameter(s)")
    problem = _Problem(cmds, base, prms, [starts[p] for p in prms])
    notes: dict[Parameter, str] = {}
    moved = _probe(problem)
    active = [i for i, m in enumerate(moved) if m >= 1.0]
    for i, m in enumerate(moved):
        if m < 1.0:
            notes[prms[i]] = f"a {PROBE:.0%} change moves the fit by {m:.2g} noise levels in all"
    rms_start = problem.channel_rms(np.zeros(len(prms)))
    cost_start = 0.5 * float(np.sum(problem.residual(np.zeros(len(prms))) ** 2))
    theta = np.zeros(len(prms))
    cov = np.full((len(prms), len(prms)), math.nan)
    message = "nothing identifiable to fit"
    cost = cost_start
    while active:
        idx = list(active)
        say(f"fitting {', '.join(prms[i].name for i in idx)}")
        lo = np.array([_bounds(prms[i], starts[prms[i]], base)[0] for i in idx])
        hi = np.array([_bounds(prms[i], starts[prms[i]], base)[1] for i in idx])

        def full(th: np.ndarray, idx: list[int] = idx) -> np.ndarray:
            out = np.zeros(len(prms))
            out[idx] = th
            return out

        def residual(th: np.ndarray, full: Callable[[np.ndarray], np.ndarray] = full) -> np.ndarray:
            return problem.residual(full(th))

        def jacobian(
            th: np.ndarray, full: Callable[[np.ndarray], np.ndarray] = full, idx: list[int] = idx
        ) -> np.ndarray:
            return problem.jacobian(full(th))[:, idx]

        res = least_squares(
            residual,
            np.clip(theta[idx], lo + 1e-12, hi - 1e-12),
            jac=jacobian,
            bounds=(lo, hi),
            method="trf",
            x_scale=1.0,
            max_nfev=max_evaluations,
        )
        theta = full(res.x)
        say("  " + ", ".join(f"{prms[i].name} {starts[prms[i]] * math.exp(theta[i]):.4g}" for i in idx))
        message = str(res.message)
        cost = float(res.cost)
        jac = np.asarray(res.jac)  # dense: the jacobian callable returns an array
        dof = max(1, jac.shape[0] - len(idx))
        s2 = 2.0 * cost / dof
        c = _covariance(jac, s2) * _correlation_time(res.fun, len(FIT_CHANNELS))
        c = c + problem.realisation_spread(theta, jac)
        se = np.sqrt(np.clip(np.diag(c), 0.0, None))
        weak = [i for i, s in zip(idx, se, strict=True) if not (Z95 * s <= math.log1p(MAX_CI))]
        cov[:] = math.nan
        for a, i in enumerate(idx):
            for b, j in enumerate(idx):
                cov[i, j] = c[a, b]
        if not weak:
            break
        for i in weak:
            s = math.sqrt(max(cov[i, i], 0.0)) if math.isfinite(cov[i, i]) else math.inf
            notes[prms[i]] = f"its 95 % interval would be x/ {math.exp(Z95 * s):.3g} (tied to another, or too weak)"
            theta[i] = 0.0
        active = [i for i in active if i not in weak]
    fits = []
    fitted_values: dict[Parameter, float] = {}
    for i, p in enumerate(prms):
        s0 = starts[p]
        if p in notes:
            fits.append(ParameterFit(p, s0, None, None, notes[p]))
            continue
        v = s0 * math.exp(theta[i])
        half = Z95 * math.sqrt(max(cov[i, i], 0.0))
        fits.append(ParameterFit(p, s0, v, (v * math.exp(-half), v * math.exp(half))))
        fitted_values[p] = v
    rms = problem.channel_rms(theta)
    return FitResult(
        log=cmds.path,
        fits=tuple(fits),
        residual_rms=rms,
        residual_rms_start=rms_start,
        noise=dict(zip(FIT_CHANNELS, map(float, problem.noise), strict=True)),
        cost_start=cost_start,
        cost=cost,
        evaluations=problem.evaluations,
        rows=int(cmds.rows.size),
        message=message,
        fitted_config=with_values(cmds.config, fitted_values, checked=False),
    )
