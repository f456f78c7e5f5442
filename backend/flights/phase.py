"""The phase-averaged view over one wingbeat: heights binned by flap phase (issue 8 section 3).

    view = phase_view(series, t0=120.0, t1=180.0, bins=36)
    # {"phase_deg": [5, 15, ...], "fuselage": {"mean", "std", "count"}, "estimate": {...}, "residual": {...}, ...}

The fuselage heaves about the system centroid, ``h(t) = H(t) + dh sin(psi(t))`` (ESTIMATORS.md section 3); the
periodic-equivalent estimator tracks the flap phase psi and models the heave (``wingbeat_height``). Over a
window, three things are binned by psi (``bins`` equal bins over [0, 360) deg; mean, standard deviation and
sample count per bin):

* ``fuselage`` - the wingbeat band of the measured height: the barometer's height (the GPS height when the
  log has no barometer) less our estimate of the centroid's height at that time (``alt``, which carries no
  heave) less the slow remainder of that difference (its centred running mean over ``SLOW_S``: the baro's
  offset and drift), so that only what moves with the wingbeat is left;
* ``estimate`` - our modelled heave (``wingbeat_height``) at the states' times;
* ``residual`` - the fuselage band less our modelled heave at the same (measurement) times: what the
  correction leaves in the heights it fuses (flat at zero when the model fits).

Samples count only while the estimator is locked on a wingbeat (``wingbeat_hz`` finite). The phase at a
measurement's time is interpolated from the states' (unwrapped).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from backend.flights.series import FlightSeries

DEFAULT_BINS = 36
MAX_BINS = 360
SLOW_S = 2.0  # s: the centred running mean removed from the measured heights (several wingbeats)
MIN_SAMPLES = 3  # locked states in the window needed for a view

FloatArray = np.ndarray


def running_mean(t: FloatArray, y: FloatArray, span: float) -> FloatArray:
    """The centred running mean of ``y`` (finite samples only) over ``span`` s at each of ``t`` (increasing)."""
    ok = np.isfinite(y)
    csum = np.r_[0.0, np.cumsum(np.where(ok, y, 0.0))]
    ccount = np.r_[0, np.cumsum(ok)]
    a = np.searchsorted(t, t - span / 2.0, side="left")
    b = np.searchsorted(t, t + span / 2.0, side="right")
    count = ccount[b] - ccount[a]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (csum[b] - csum[a]) / np.maximum(count, 1), np.nan)


def bin_by_phase(phase_rad: FloatArray, y: FloatArray, bins: int = DEFAULT_BINS) -> dict[str, list[Any]]:
    """Mean, standard deviation and count of the finite ``y`` in each of ``bins`` equal phase bins over
    [0, 2 pi) (phase in rad, any winding); None where a bin holds no sample."""
    ok = np.isfinite(phase_rad) & np.isfinite(y)
    idx = np.minimum((np.mod(phase_rad[ok], 2 * np.pi) / (2 * np.pi) * bins).astype(np.int64), bins - 1)
    values = y[ok]
    count = np.bincount(idx, minlength=bins)
    total = np.bincount(idx, weights=values, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / count
        square = np.bincount(idx, weights=(values - mean[idx]) ** 2, minlength=bins)
        std = np.sqrt(square / count)

    def listed(x: FloatArray) -> list[float | None]:
        return [float(v) if c > 0 and np.isfinite(v) else None for v, c in zip(x.tolist(), count.tolist(),
                                                                                 strict=True)]

    return {"mean": listed(mean), "std": listed(std), "count": count.astype(int).tolist()}


def phase_centres(bins: int) -> list[float]:
    """Each bin's centre, deg."""
    return ((np.arange(bins) + 0.5) * 360.0 / bins).tolist()


def _empty(bins: int, lo: float, hi: float, note: str, source: str | None = None) -> dict[str, Any]:
    nothing = {"mean": [None] * bins, "std": [None] * bins, "count": [0] * bins}
    return {"t0": lo, "t1": hi, "bins": bins, "phase_deg": phase_centres(bins), "source": source,
            "freq_hz": None, "amplitude_m": None, "samples": 0, "estimate_samples": 0,
            "fuselage": nothing, "estimate": nothing, "residual": nothing, "note": note}


def phase_view(series: FlightSeries, t0: float | None = None, t1: float | None = None,
               bins: int = DEFAULT_BINS) -> dict[str, Any]:
    """The phase-averaged view of ``series`` over [t0, t1] (s; default the whole flight), JSON-ready (module
    docstring). ``note`` says why a view is empty (no wingbeat estimate, no lock in the window, no height
    measurement). Raises ValueError for a bad window or bin count."""
    if not 2 <= bins <= MAX_BINS:
        raise ValueError(f"bins must be 2..{MAX_BINS}, got {bins}")
    lo = float(series.t[0]) if t0 is None else float(t0)
    hi = float(series.t[-1]) if t1 is None else float(t1)
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise ValueError(f"the window must have t1 > t0, got t0={lo:g}, t1={hi:g}")
    if "wingbeat_phase" not in series.columns:
        why = series.absent.get("wingbeat_phase", "no wingbeat estimate")
        return _empty(bins, lo, hi, f"no phase-averaged view: {why}")
    t = series.t
    a, b = int(np.searchsorted(t, lo, side="left")), int(np.searchsorted(t, hi, side="right"))
    locked = np.isfinite(series.columns["wingbeat_hz"][a:b])
    if int(locked.sum()) < MIN_SAMPLES:
        return _empty(bins, lo, hi, "the wingbeat estimator is not locked on a wingbeat in this window")
    # the states around the window (the measurements' slow part reaches SLOW_S beyond it): phase unwrapped there
    wa = int(np.searchsorted(t, lo - SLOW_S, side="left"))
    wb = int(np.searchsorted(t, hi + SLOW_S, side="right"))
    tw = t[wa:wb]
    phase_w = np.unwrap(np.radians(series.columns["wingbeat_phase"][wa:wb]))  # (NaN-free: the estimator runs)
    heave_w = series.columns["wingbeat_height"][wa:wb]
    hz_w = series.columns["wingbeat_hz"][wa:wb]
    inside = slice(a - wa, b - wa)
    st = tw[inside][locked]
    out = _empty(bins, lo, hi, "")
    out["note"] = None
    out["estimate"] = bin_by_phase(phase_w[inside][locked], heave_w[inside][locked], bins)
    out["estimate_samples"] = int(st.size)
    out["freq_hz"] = float(np.median(series.columns["wingbeat_hz"][a:b][locked]))
    if "wingbeat_amplitude" in series.columns:
        out["amplitude_m"] = float(np.median(series.columns["wingbeat_amplitude"][a:b][locked]))
    source, name = next(((s, n) for s, n in (("baro", "alt_baro"), ("gps", "alt_gps"))
                         if series.base_of(n) is not None and series.bases[s][0].size), (None, None))
    if source is None or name is None:
        why = series.absent.get("alt_baro", "the log has no barometer or GPS heights")
        out["note"] = f"no measured height to bin: {why}"
        return out
    mt, cols = series.bases[source]
    # measurements inside the window (and the slow part's span around it) while the estimator is locked
    ma = int(np.searchsorted(mt, lo - SLOW_S, side="left"))
    mb = int(np.searchsorted(mt, hi + SLOW_S, side="right"))
    mt, h = mt[ma:mb], cols[name][ma:mb]
    centroid = np.interp(mt, tw, series.columns["alt"][wa:wb])
    diff = h - centroid
    band = diff - running_mean(mt, diff, SLOW_S)
    nearest = np.clip(np.searchsorted(tw, mt), 0, tw.size - 1)
    use = (mt >= lo) & (mt <= hi) & (mt >= tw[0]) & (mt <= tw[-1]) & np.isfinite(hz_w[nearest])
    phase = np.interp(mt[use], tw, phase_w)
    model = np.interp(mt[use], tw, heave_w)
    out["fuselage"] = bin_by_phase(phase, band[use], bins)
    out["residual"] = bin_by_phase(phase, band[use] - model, bins)
    out["samples"] = int(np.isfinite(band[use]).sum())
    out["source"] = source
    out["note"] = None if out["samples"] else f"no {source} sample while the estimator is locked in this window"
    return out


__all__ = ["DEFAULT_BINS", "MAX_BINS", "SLOW_S", "bin_by_phase", "phase_centres", "phase_view", "running_mean"]
