"""Linear Kalman filter core (Joseph form), fading memory and H-infinity variants, innovation records.

The model (ESTIMATORS.md sections 4-5), state ``x`` (n,), covariance ``P`` (n, n), input term
``Bu = B @ u`` (n,), measurement ``z`` (m,)::

    x_k = F x_{k-1} + B u_k + w      w ~ N(0, Q)
    z_k = H x_k + v                  v ~ N(0, R)

Predict (eq. 26-27, with the fading factor lambda of eq. 43; lambda = 1 is the plain filter)::

    x- = F x + B u                   # propagate the mean
    P- = lambda^2 F P F^T + Q        # propagate (and, for lambda > 1, inflate) the covariance

Update, Kalman (eq. 28-31, covariance in Joseph form so that P stays symmetric positive definite even
with a sub-optimal gain or round-off)::

    nu = z - H x-                    # innovation
    S  = H P- H^T + R                # innovation covariance
    K  = P- H^T S^-1                 # gain
    x  = x- + K nu                   # corrected mean
    P  = (I - K H) P- (I - K H)^T + K R K^T      # Joseph form of P = (I - K H) P-

Update, H-infinity (D. Simon, Optimal State Estimation, ch. 11; ESTIMATORS.md section 5). Simon writes
one combined step ``x_{k+1} = F x + B a + F K (z - H x)``, ``P_{k+1} = F P M^-1 F^T + Q`` with
``M = I - theta S_bar P + H^T R^-1 H P``. It splits exactly into the usual predict above and this
a-posteriori step (``F K nu`` and ``F P M^-1 F^T`` are the predict of ``K nu`` and ``P M^-1``)::

    S_bar = L^T S_w L                # weight of the estimated combination y = L x (here L = I)
    A  = P^-1 - theta S_bar + H^T R^-1 H     # must stay positive definite (the bound is achievable)
    P+ = A^-1                        # = P M^-1, the same matrix, computed symmetric
    K  = P+ H^T R^-1                 # = P M^-1 H^T R^-1, Simon's gain
    x  = x- + K nu

``theta`` is the performance bound (``theta = 0`` is the Kalman filter in information form). When ``A``
is not positive definite the requested bound cannot be met: the step then falls back to the Kalman
update and reports ``bound_ok = False``. The bound is applied at measurement epochs only, so running
the predict at a higher rate (IMU) does not change its meaning.

Innovation records. Every update reports ``nu``, ``S``, the normalised innovation squared
``NIS = nu^T S^-1 nu`` and the test ratio ``NIS / gate^2`` (``gate`` in standard deviations; for a scalar
measurement this is PX4's ``nu^2 / (gate^2 S)``). The measurement is accepted, and fused, when the test
ratio is <= 1; ``gate = inf`` disables gating and ``gate = 0`` only computes the record (test ratio
inf, never fused). Rejected measurements leave ``x`` and ``P`` untouched.

Layers: njit kernels on arrays (``predict``, ``update``, ``hinf_update``) that modify ``x`` and ``P`` in
place and allocate nothing in the predict (the hot loop at IMU rate), and ``KalmanFilter``, a thin
stateful wrapper used by streaming code and tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit

FloatArray = np.ndarray
Variant = Literal["kalman", "fading", "hinf"]
VARIANTS: tuple[str, ...] = ("kalman", "fading", "hinf")


# --------------------------------------------------------------------------- small dense helpers
@njit(cache=True, inline="always")
def _cholesky(a: FloatArray) -> tuple[FloatArray, bool]:
    """Lower Cholesky factor of a symmetric matrix and whether it is positive definite."""
    n = a.shape[0]
    low = np.zeros((n, n))
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= low[j, k] * low[j, k]
        if not d > 0.0:  # also catches NaN
            return low, False
        low[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            low[i, j] = s / low[j, j]
    return low, True


@njit(cache=True, inline="always")
def spd_inverse(a: FloatArray) -> tuple[FloatArray, bool]:
    """Inverse of a symmetric positive-definite matrix by Cholesky; ``ok`` is False when it is not SPD."""
    n = a.shape[0]
    inv = np.zeros((n, n))
    if n == 1:  # the common scalar measurement
        if not a[0, 0] > 0.0:
            return inv, False
        inv[0, 0] = 1.0 / a[0, 0]
        return inv, True
    low, ok = _cholesky(a)
    if not ok:
        return inv, False
    linv = np.zeros((n, n))  # L^-1 by forward substitution
    for j in range(n):
        linv[j, j] = 1.0 / low[j, j]
        for i in range(j + 1, n):
            s = 0.0
            for k in range(j, i):
                s -= low[i, k] * linv[k, j]
            linv[i, j] = s / low[i, i]
    for i in range(n):  # A^-1 = L^-T L^-1
        for j in range(i, n):
            s = 0.0
            for k in range(j, n):
                s += linv[k, i] * linv[k, j]
            inv[i, j] = s
            inv[j, i] = s
    return inv, True


@njit(cache=True)
def is_positive_definite(a: FloatArray) -> bool:
    """Whether a symmetric matrix is positive definite (Cholesky succeeds)."""
    return _cholesky(a)[1]


@njit(cache=True, inline="always")
def _matmul(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a @ b`` by loops (faster than a BLAS call for these tiny matrices)."""
    out = np.zeros((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            aik = a[i, k]
            for j in range(b.shape[1]):
                out[i, j] += aik * b[k, j]
    return out


@njit(cache=True, inline="always")
def _innovation(x: FloatArray, p: FloatArray, z: FloatArray, h: FloatArray,
                r: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``nu = z - H x``, ``S = H P H^T + R`` and ``P H^T`` (n, m)."""
    n, m = x.shape[0], z.shape[0]
    nu = np.empty(m)
    pht = np.zeros((n, m))
    for i in range(m):
        s = z[i]
        for k in range(n):
            s -= h[i, k] * x[k]
        nu[i] = s
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(n):
                s += p[i, k] * h[j, k]
            pht[i, j] = s
    cov = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            s = r[i, j]
            for k in range(n):
                s += h[i, k] * pht[k, j]
            cov[i, j] = s
    return nu, cov, pht


@njit(cache=True, inline="always")
def _nis(nu: FloatArray, s_inv: FloatArray) -> float:
    m = nu.shape[0]
    total = 0.0
    for i in range(m):
        for j in range(m):
            total += nu[i] * s_inv[i, j] * nu[j]
    return total


# --------------------------------------------------------------------------- functional core
@njit(cache=True)
def predict(x: FloatArray, p: FloatArray, f: FloatArray, bu: FloatArray, q: FloatArray,
            fading: float, work: FloatArray) -> None:
    """Time update in place: ``x <- F x + Bu``, ``P <- fading^2 F P F^T + Q``.

    ``work`` is an (n, n) scratch array (keeps the IMU-rate loop free of allocations); ``fading`` is the
    fading-memory factor lambda (1 for the Kalman filter).
    """
    n = x.shape[0]
    lam2 = fading * fading
    for i in range(n):  # x- = F x + B u, using work[:, 0] as the temporary
        s = bu[i]
        for k in range(n):
            s += f[i, k] * x[k]
        work[i, 0] = s
    for i in range(n):
        x[i] = work[i, 0]
    for i in range(n):  # work = F P
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += f[i, k] * p[k, j]
            work[i, j] = s
    for i in range(n):  # P- = lambda^2 (F P) F^T + Q, symmetric by construction
        for j in range(i, n):
            s = 0.0
            for k in range(n):
                s += work[i, k] * f[j, k]
            v = lam2 * s + 0.5 * (q[i, j] + q[j, i])
            p[i, j] = v
            p[j, i] = v


@njit(cache=True, inline="always")
def _joseph(x: FloatArray, p: FloatArray, nu: FloatArray, s_inv: FloatArray, pht: FloatArray,
            h: FloatArray, r: FloatArray) -> None:
    """Kalman correction in place with the gain ``K = P H^T S^-1`` and the Joseph covariance form."""
    n, m = x.shape[0], nu.shape[0]
    gain = _matmul(pht, s_inv)  # K = P- H^T S^-1
    for i in range(n):  # x = x- + K nu
        s = 0.0
        for j in range(m):
            s += gain[i, j] * nu[j]
        x[i] += s
    ikh = np.empty((n, n))  # I - K H
    for i in range(n):
        for j in range(n):
            v = 1.0 if i == j else 0.0
            for k in range(m):
                v -= gain[i, k] * h[k, j]
            ikh[i, j] = v
    ikh_p = _matmul(ikh, p)
    gain_r = _matmul(gain, r)
    for i in range(n):  # P = (I - K H) P- (I - K H)^T + K R K^T  (Joseph form), symmetric
        for j in range(i, n):
            v = 0.0
            for k in range(n):
                v += ikh_p[i, k] * ikh[j, k]
            for k in range(m):
                v += gain_r[i, k] * gain[j, k]
            p[i, j] = v
            p[j, i] = v


@njit(cache=True, inline="always")
def _update_scalar(x: FloatArray, p: FloatArray, z: float, h: FloatArray, r: float,
                   gate: float) -> tuple[FloatArray, FloatArray, float, float, bool]:
    """``update`` for one scalar measurement (m = 1): the same equations without matrix temporaries."""
    n = x.shape[0]
    pht = np.empty(n)  # P- h^T
    nu = z
    for i in range(n):
        nu -= h[0, i] * x[i]
        v = 0.0
        for k in range(n):
            v += p[i, k] * h[0, k]
        pht[i] = v
    s = r
    for i in range(n):
        s += h[0, i] * pht[i]
    nu_arr, cov = np.full(1, nu), np.full((1, 1), s)
    if not s > 0.0:
        return nu_arr, cov, np.inf, np.inf, False
    nis = nu * nu / s
    ratio = nis / (gate * gate) if gate > 0.0 else np.inf
    if not ratio <= 1.0:
        return nu_arr, cov, nis, ratio, False
    gain = pht / s  # K = P- h^T / S
    for i in range(n):  # x = x- + K nu
        x[i] += gain[i] * nu
    ikh_p = np.empty((n, n))  # (I - K h) P-
    for i in range(n):
        for j in range(n):
            v = p[i, j]
            for k in range(n):
                v -= gain[i] * h[0, k] * p[k, j]
            ikh_p[i, j] = v
    for i in range(n):  # P = (I - K h) P- (I - K h)^T + K r K^T  (Joseph form), symmetric
        for j in range(i, n):
            v = ikh_p[i, j] + r * gain[i] * gain[j]
            for k in range(n):
                v -= ikh_p[i, k] * h[0, k] * gain[j]
            p[i, j] = v
            p[j, i] = v
    return nu_arr, cov, nis, ratio, True


@njit(cache=True)
def update(x: FloatArray, p: FloatArray, z: FloatArray, h: FloatArray, r: FloatArray,
           gate: float) -> tuple[FloatArray, FloatArray, float, float, bool]:
    """Kalman measurement update in place (Joseph form), gated.

    Returns ``(nu, S, nis, test_ratio, accepted)``; ``test_ratio = NIS / gate^2``, accepted when <= 1.
    A non-positive-definite ``S`` rejects the measurement (``nis = test_ratio = inf``).
    """
    if z.shape[0] == 1:
        return _update_scalar(x, p, z[0], h, r[0, 0], gate)
    nu, cov, pht = _innovation(x, p, z, h, r)
    s_inv, ok = spd_inverse(cov)
    if not ok:
        return nu, cov, np.inf, np.inf, False
    nis = _nis(nu, s_inv)
    ratio = nis / (gate * gate) if gate > 0.0 else np.inf
    if not ratio <= 1.0:
        return nu, cov, nis, ratio, False
    _joseph(x, p, nu, s_inv, pht, h, r)
    return nu, cov, nis, ratio, True


@njit(cache=True)
def hinf_update(x: FloatArray, p: FloatArray, z: FloatArray, h: FloatArray, r: FloatArray,
                theta: float, s_bar: FloatArray,
                gate: float) -> tuple[FloatArray, FloatArray, float, float, bool, bool]:
    """H-infinity measurement update in place (Simon ch. 11, a-posteriori form), gated like ``update``.

    Returns ``(nu, S, nis, test_ratio, accepted, bound_ok)``. ``bound_ok`` is False when
    ``P^-1 - theta S_bar + H^T R^-1 H`` is not positive definite; the step is then a Kalman update.
    """
    n, m = x.shape[0], z.shape[0]
    nu, cov, pht = _innovation(x, p, z, h, r)
    s_inv, ok = spd_inverse(cov)
    if not ok:
        return nu, cov, np.inf, np.inf, False, True
    nis = _nis(nu, s_inv)
    ratio = nis / (gate * gate) if gate > 0.0 else np.inf
    if not ratio <= 1.0:
        return nu, cov, nis, ratio, False, True
    p_inv, ok_p = spd_inverse(p)
    r_inv, ok_r = spd_inverse(r)
    bound_ok = False
    if ok_p and ok_r:
        a = p_inv - theta * s_bar + _matmul(_matmul(h.T, r_inv), h)  # A = P^-1 - theta S_bar + H^T R^-1 H
        p_post, bound_ok = spd_inverse(a)  # P+ = A^-1 = P M^-1
    if not bound_ok:
        _joseph(x, p, nu, s_inv, pht, h, r)
        return nu, cov, nis, ratio, True, False
    gain = _matmul(_matmul(p_post, h.T), r_inv)  # K = P M^-1 H^T R^-1
    for i in range(n):  # x = x- + K nu
        s = 0.0
        for j in range(m):
            s += gain[i, j] * nu[j]
        x[i] += s
    for i in range(n):
        for j in range(n):
            p[i, j] = p_post[i, j]
    return nu, cov, nis, ratio, True, True


# --------------------------------------------------------------------------- records and wrapper
@dataclass(frozen=True, slots=True)
class Innovation:
    """One fusion's record.

    innovation ``nu = z - H x-`` (m,) and its covariance ``S`` (m, m) in the measurement's units;
    ``nis = nu^T S^-1 nu``; ``test_ratio = nis / gate^2`` (accepted when <= 1); ``bound_ok`` is False
    when an H-infinity step could not meet its bound. ``t`` (s) and ``source`` name the measurement.
    """

    innovation: FloatArray
    covariance: FloatArray
    nis: float
    test_ratio: float
    accepted: bool
    bound_ok: bool = True
    t: float = 0.0
    source: str = ""


def _finite(name: str, arr: FloatArray, shape: tuple[int, ...]) -> FloatArray:
    out = np.ascontiguousarray(arr, dtype=np.float64)
    if out.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} contains non-finite values")
    return out


class KalmanFilter:
    """Stateful linear filter over the njit kernels: Kalman, fading memory or H-infinity.

    x0 (n,), P0 (n, n) symmetric positive definite; ``fading`` is lambda (used by "fading");
    ``theta`` and ``s_bar`` (n, n, default identity) are the H-infinity bound and weight (used by "hinf").
    """

    def __init__(self, x0: FloatArray, p0: FloatArray, variant: Variant = "kalman",
                 fading: float = 1.02, theta: float = 0.0, s_bar: FloatArray | None = None) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        x0 = np.asarray(x0, dtype=np.float64)
        n = x0.shape[0] if x0.ndim == 1 else -1
        if n < 1:
            raise ValueError(f"x0 must be a vector, got shape {x0.shape}")
        self.x = _finite("x0", x0, (n,)).copy()
        self.P = _finite("P0", p0, (n, n)).copy()
        if not is_positive_definite(0.5 * (self.P + self.P.T)):
            raise ValueError("P0 must be symmetric positive definite")
        if not (np.isfinite(fading) and fading >= 1.0):
            raise ValueError(f"fading must be a finite lambda >= 1, got {fading}")
        if not (np.isfinite(theta) and theta >= 0.0):
            raise ValueError(f"theta must be finite and >= 0, got {theta}")
        self.variant = variant
        self.fading = fading if variant == "fading" else 1.0
        self.theta = theta
        self.s_bar = np.eye(n) if s_bar is None else _finite("s_bar", s_bar, (n, n))
        self._work = np.empty((n, n))

    def predict(self, f: FloatArray, q: FloatArray, bu: FloatArray | None = None) -> None:
        """Time update with transition F (n, n), process noise Q (n, n), input term B u (n,)."""
        n = self.x.shape[0]
        bu_arr = np.zeros(n) if bu is None else _finite("Bu", bu, (n,))
        predict(self.x, self.P, _finite("F", f, (n, n)), bu_arr, _finite("Q", q, (n, n)), self.fading,
                self._work)

    def update(self, z: FloatArray, h: FloatArray, r: FloatArray, gate: float = np.inf,
               t: float = 0.0, source: str = "") -> Innovation:
        """Measurement update with z (m,), H (m, n), R (m, m); returns the innovation record."""
        n = self.x.shape[0]
        z_arr = np.atleast_1d(np.asarray(z, dtype=np.float64))
        m = z_arr.shape[0]
        z_arr = _finite("z", z_arr, (m,))
        h_arr = _finite("H", np.atleast_2d(h), (m, n))
        r_arr = _finite("R", np.atleast_2d(r), (m, m))
        if not gate >= 0.0:
            raise ValueError(f"gate must be >= 0 (inf disables gating, 0 only records), got {gate}")
        if self.variant == "hinf":
            nu, cov, nis, ratio, ok, bound = hinf_update(self.x, self.P, z_arr, h_arr, r_arr, self.theta,
                                                         self.s_bar, gate)
        else:
            nu, cov, nis, ratio, ok = update(self.x, self.P, z_arr, h_arr, r_arr, gate)
            bound = True
        return Innovation(nu, cov, float(nis), float(ratio), bool(ok), bool(bound), float(t), source)
