"""Output-only streaming identification: covariance-driven stochastic subspace identification (SSI-cov).

From sensor channels alone (accelerometers, strain gauges... ``y_k`` (l,)), identify the lightly
damped modes over a sliding window, with a confidence measure, and the orientation angle of the
two lowest modes.

**Running correlation sums.** For the window's samples ``y_0 .. y_{N-1}`` the estimator keeps

    R_i = sum_k y_{k+i} y_k^T        (l, l),  i = 0 .. 2p     (p block rows)

up to date: a new sample adds its products with the ``2p + 1`` newest ones, the sample leaving
the window subtracts its products — ``O(p l^2)`` per sample, independent of the window length. An
identification then never touches the samples: it divides by the pair counts (``N - i``, unbiased
correlations), scales the channels by ``1/sqrt(diag R_0)`` (channels of different kinds and units
weigh alike; the poles do not depend on it), and stacks the block Hankel matrix

    H = [R_{a+b+1}]_{a,b = 0..p-1}     (p l, p l)

whose SVD gives the observability matrix ``O = U_n S_n^{1/2}`` for each model order ``n``;
``C = O[:l]``, ``A = O_up^+ O_down`` (shift structure), poles ``mu = eig(A)``,
``s = log(mu) / dt`` and mode shapes at the sensors ``C psi`` (scaled back to SI channel units).
One SVD and one Cholesky factorization serve every model order: each order's ``A`` is similar to
a leading block of one matrix (:func:`ssi_poles`), so an order costs one real eigendecomposition.
The sums are recomputed from the ring buffer every ``recompute_every`` samples (and by
:meth:`StreamingSSI.recompute`) so that round-off of the running add/subtract (cancellation after
a large transient leaves the window) cannot accumulate.

**Stabilization and selection.** Poles of orders ``n_min .. n_max`` (step 2) are physical when
``Im s > 0``, the damping ratio lies in ``(min_damping, max_damping)`` and the frequency in
``freq_range_hz``; a pole is *stable* when the next lower order has one within ``freq_tol``
(relative frequency), ``damping_tol`` (absolute damping ratio) and with MAC >= ``mac_tol``. Stable
poles are grouped by frequency (gaps > ``freq_tol``), groups that hold two poles of one order are
split by rank within each order (close modes), and groups present in at least
``min_stable_fraction`` of the orders are modes. A mode reports the median frequency and damping
over its group and, as **confidence**, their scatter over the model orders (standard deviation),
and the shape of the member closest to the median (of tied members the lower frequency). The two
lowest modes give the orientation angle.

**Orientation angle from sensor shapes.**

* sensor metric (:func:`sensor_angle`): ``arccos |psi_1^H W psi_2| / (|psi_1|_W |psi_2|_W)`` over
  the channels (``W`` diagonal channel weights, default the inverse channel variances when kinds
  are mixed, else 1): the translation metric restricted to the sensor points. Not 90 deg at
  ``lambda = 0``: orthogonal modes are not orthogonal when sampled at a few points; compare it with
  the model's modes sampled the same way (:func:`model_sensor_angle`).
* model-based metric (:class:`ModalProjection`, SEREP-like): the identified channel shape
  ``psi_j`` of eigenvalue ``s_j`` is fitted by the first ``r`` in-vacuo modes ``Phi_r``
  (mass-normalized) through the sensors' output rows at that eigenvalue,
  ``q_j = argmin |C(s_j) Phi_r q - psi_j|``, ``C(s) = C_d + s C_v + s^2 C_a``; the expanded shape
  ``W_j = Phi_r q_j`` gives the mass-metric angle, ``<W_1, W_2>_M = q_1^H q_2``. Assumptions: the
  aeroelastic modes lie (nearly) in the span of the first ``r`` in-vacuo modes (true for the two
  lowest modes well before and near coalescence: they mix the (m, 1) modes), ``r <= l`` with
  ``C(s) Phi_r`` well conditioned (the layout sees those modes), and the model's mass matrix and
  in-vacuo shapes are right — the flight condition (lambda) is *not* needed. The fit residual is
  reported; a large one flags a violated assumption.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np
from scipy.linalg.lapack import dgeev, dgesv, dtrtri

from ..analysis.orientation import orientation_angle
from ..model.sensors import SensorModel

_EPS = float(np.finfo(float).eps)


PENDING_BLOCK = 64  # pushed samples gathered before they enter the correlation sums as one block


class NotReady(RuntimeError):  # noqa: N818 -- same name as the DMD estimator's
    """Raised by :meth:`StreamingSSI.identify` while the window holds too few samples."""


@dataclass(frozen=True)
class IdentifiedMode:
    """One stable mode: frequency [Hz], damping ratio, their scatter over model orders, shape at the sensors."""

    frequency_hz: float
    damping_ratio: float
    frequency_std_hz: float
    damping_std: float
    shape: np.ndarray  # (l,) complex, SI channel units, unit Euclidean norm, largest entry real positive
    s: complex  # continuous eigenvalue [1/s] of the representative pole
    count: int  # model orders in which it is stable

    @property
    def omega(self) -> float:
        return 2 * np.pi * self.frequency_hz


@dataclass(frozen=True)
class SSIResult:
    """Modes of one window, sorted by frequency, and every pole of the stabilization diagram."""

    modes: list[IdentifiedMode]
    orders: np.ndarray  # model orders evaluated
    poles: list[np.ndarray]  # per order: continuous eigenvalues of the physical poles [1/s]
    singular_values: np.ndarray  # of the scaled block Hankel matrix
    n_samples: int
    dt: float
    angle_deg: float | None  # sensor-metric angle of the two lowest modes (None if fewer than 2)

    @property
    def frequencies_hz(self) -> np.ndarray:
        return np.array([m.frequency_hz for m in self.modes])

    @property
    def damping_ratios(self) -> np.ndarray:
        return np.array([m.damping_ratio for m in self.modes])

    @property
    def shapes(self) -> np.ndarray:
        """(l, k) complex channel shapes."""
        return np.column_stack([m.shape for m in self.modes]) if self.modes else np.zeros((0, 0), complex)

    def lowest_pair(self) -> tuple[IdentifiedMode, IdentifiedMode] | None:
        return (self.modes[0], self.modes[1]) if len(self.modes) >= 2 else None


def mac(a: np.ndarray, b: np.ndarray) -> float:
    """Modal assurance criterion ``|a^H b|^2 / (|a|^2 |b|^2)`` of two complex vectors."""
    na, nb = np.vdot(a, a).real, np.vdot(b, b).real
    return float(abs(np.vdot(a, b)) ** 2 / (na * nb)) if na > 0 and nb > 0 else 0.0


def _normalize(v: np.ndarray) -> np.ndarray:
    """Unit norm, largest entry real positive."""
    a = np.abs(v)
    j = int(a.argmax())
    n = max(math.sqrt(a @ a), 1e-300)
    return v * (abs(v[j]) / (v[j] * n)) if a[j] > 0 else v / n


def _median(x: list[float]) -> float:
    """Median of a short list (as numpy's: the mean of the two middle values for an even count)."""
    xs = sorted(x)
    h = len(xs) // 2
    return xs[h] if len(xs) % 2 else (xs[h - 1] + xs[h]) / 2


def _std(x: list[float]) -> float:
    """Population standard deviation of a short list (``np.std``)."""
    m = sum(x) / len(x)
    return math.sqrt(sum((v - m) ** 2 for v in x) / len(x))


def hankel_from_correlations(R: np.ndarray, p: int) -> np.ndarray:
    """Block Hankel ``[R_{a+b+1}]`` (p l, p l) from correlations R (>= 2p, l, l) (lag 0 first)."""
    l = R.shape[1]
    idx = np.arange(p)[:, None] + np.arange(p)[None, :] + 1  # (p, p) lags
    return R[idx].transpose(0, 2, 1, 3).reshape(p * l, p * l)


@dataclass(frozen=True)
class PoleSet:
    """Candidate poles of every model order, flat: the ``Im mu > 0`` half of each conjugate pair.

    Sorted by order, then in LAPACK's order within an order. Shapes have any scale (MAC and the
    selection are scale-free); ``contribution`` is relative to the order's strongest pole (over all
    its poles, real ones included).
    """

    s: np.ndarray  # (m,) continuous eigenvalues [1/s]
    order_index: np.ndarray  # (m,) index into the model orders
    shapes: np.ndarray  # (l, m) complex channel shapes
    contribution: np.ndarray  # (m,)


def ssi_poles(H: np.ndarray, l: int, orders: Sequence[int], dt: float, channel_scale: np.ndarray | None = None,
              svd: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> tuple[PoleSet, np.ndarray]:
    """Poles, channel shapes and modal contributions of every model order from a block Hankel matrix (shift algorithm).

    Returns the :class:`PoleSet` (contributions: ``|C psi_j| |(Psi^-1 G)_j|`` of each pole to the
    lag-1 correlation matrix, relative to the order's largest) and the singular values of H.
    ``channel_scale`` (l,) multiplies the shapes' rows (back to SI channel units).
    """
    if svd is None:
        U, sv, Vt = np.linalg.svd(H)
    else:
        U, sv, Vt = svd
    n_top = int(min(np.max(orders), len(sv), H.shape[0] - l))
    # Shift equation O_up A = O_down with O = U_n S_n^(1/2): A is similar to W_n = Gu_n^-1 Hu_n, the
    # leading blocks of Gu = U_up^T U_up and Hu = U_up^T U_down (U_up nearly orthonormal: well
    # conditioned). With the Cholesky factor Gu = L L^T (L_n = L[:n, :n] is that of Gu_n), W_n is
    # similar to B_n = L_n^-1 Hu_n L_n^-T, the leading block of the one matrix B = L^-1 Hu L^-T
    # (triangular factors keep leading blocks): one factorization serves every order and each order
    # costs one real eigendecomposition. The eigenvectors psi' of B_n give W_n's, L_n^-T psi', the
    # channel shapes U[:l, :n] L_n^-T psi' = (U[:l] L^-T)[:, :n] psi' and Psi^-1 G = Psi'^-1 L_n^T G.
    Uu, Ud = U[:-l, :n_top], U[l:, :n_top]
    L = np.linalg.cholesky(Uu.T @ Uu)
    Li, info = dtrtri(L, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("singular Cholesky factor of U_up^T U_up")
    B = Li @ (Uu.T @ Ud) @ Li.T
    Cu = U[:l, :n_top] @ Li.T
    SV = sv[:n_top, None] * Vt[:n_top, :l]  # S^(1/2) G with G = S^(1/2) V^T[:, :l] (controllability block)
    ns = np.minimum(np.asarray(orders, dtype=int), n_top)
    K, N = len(ns), int(ns.max())
    WR, WI, VR, X = np.zeros((K, N)), np.zeros((K, N)), np.zeros((K, N, N)), np.zeros((K, N, l))
    for j, n in enumerate(ns.tolist()):
        wr, wi, _, vr, info = dgeev(B[:n, :n], compute_vl=0)
        if info == 0:
            *_, X[j, :n], info = dgesv(vr, L[:n, :n].T @ SV[:n])
        if info != 0:
            raise np.linalg.LinAlgError(f"eigendecomposition failed at model order {n} (LAPACK info {info})")
        WR[j, :n], WI[j, :n], VR[j, :n, :n] = wr, wi, vr
    valid = np.arange(N)[None, :] < ns[:, None]  # (K, N) columns of each order
    # LAPACK returns a complex pair as consecutive real columns (re, im) with Im mu > 0 first:
    # psi = v_re + i v_im, its conjugate v_re - i v_im. Norms then follow in real arithmetic:
    # |C psi|^2 = |C v_re|^2 + |C v_im|^2, and the rows of Psi^-1 G for the pair are
    # (x_re -/+ i x_im) / 2 with X = V^-1 L^T G.
    first = WI > 0
    second = np.zeros_like(first)
    second[:, 1:] = first[:, :-1]
    P = Cu[:, :N] @ VR  # (K, l, N)
    pn2, xn2 = np.einsum("kij,kij->kj", P, P), np.einsum("kij,kij->ki", X, X)

    def pair_sum(a: np.ndarray) -> np.ndarray:
        out = a.copy()
        out[:, :-1] += np.where(first[:, :-1], a[:, 1:], 0.0)
        out[:, 1:] += np.where(second[:, 1:], a[:, :-1], 0.0)
        return out

    contrib = np.sqrt(pair_sum(pn2) * pair_sum(xn2)) * np.where(first | second, 0.5, 1.0) * valid
    cmax = contrib.max(axis=1)
    jj, kk = np.nonzero(first)
    shapes = (P[jj, :, kk] + 1j * P[jj, :, kk + 1]).T
    if channel_scale is not None:
        shapes = channel_scale[:, None] * shapes
    rel = np.divide(contrib[jj, kk], cmax[jj], out=np.ones(len(jj)), where=cmax[jj] > 0)
    s = np.log(WR[jj, kk] + 1j * WI[jj, kk]) / dt
    return PoleSet(s, jj, shapes, rel), sv


@dataclass
class StabilizationSettings:
    """Pole selection (see the module docstring)."""

    min_damping: float = -0.05
    max_damping: float = 0.45
    freq_range_hz: tuple[float, float] = (1.0, np.inf)
    freq_tol: float = 0.03
    damping_tol: float = 0.1
    mac_tol: float = 0.9
    min_stable_fraction: float = 0.4
    min_contribution: float = 0.005  # relative to the order's strongest pole


def select_modes(orders: Sequence[int], poles: PoleSet, dt: float,
                 st: StabilizationSettings) -> tuple[list[IdentifiedMode], list[np.ndarray]]:
    """Stable modes from every order's poles (stabilization diagram). Returns (modes, physical poles per order).

    Poles contributing less than ``min_contribution`` of their order's largest are dropped as noise modes.
    """
    nyq = 0.5 / dt
    f_hi = min(st.freq_range_hz[1], 0.98 * nyq)
    s = poles.s
    mag = np.abs(s)
    zeta = np.divide(-s.real, mag, out=np.ones_like(mag), where=mag > 0)
    f = mag / (2 * np.pi)
    keep = ((s.imag > 1e-9 * mag) & (zeta > st.min_damping) & (zeta < st.max_damping)
            & (f >= st.freq_range_hz[0]) & (f <= f_hi) & (poles.contribution >= st.min_contribution))
    s, f, zeta, oi, V = s[keep], f[keep], zeta[keep], poles.order_index[keep], poles.shapes[:, keep]
    bounds = [0, *np.searchsorted(oi, np.arange(1, len(orders))).tolist(), len(oi)]
    phys_s = [s[i:j] for i, j in pairwise(bounds)]
    # stable poles: a match in the next lower order in frequency and damping, then MAC. The pairs
    # (hi in order j, lo in order j - 1) are the blocks next to the diagonal of the flat list.
    counts = np.diff(bounds)
    n_lo = np.where(oi > 0, counts[oi - 1], 0)
    hi = np.repeat(np.arange(len(oi)), n_lo)
    start = np.cumsum(n_lo) - n_lo
    lo = np.repeat(np.asarray(bounds)[oi - 1] - start, n_lo) + np.arange(len(hi))
    near = (np.abs(f[lo] - f[hi]) <= st.freq_tol * f[hi]) & (np.abs(zeta[lo] - zeta[hi]) <= st.damping_tol)
    hi, lo = hi[near], lo[near]
    Vn = V / np.sqrt(np.einsum("ij,ij->j", V.conj(), V).real)
    macs = np.abs(np.einsum("ij,ij->j", Vn[:, hi].conj(), Vn[:, lo])) ** 2
    members = np.unique(hi[macs >= st.mac_tol])  # flat order: by model order, then LAPACK's
    if not len(members):
        return [], phys_s
    members = members[np.argsort(f[members], kind="stable")]
    # the rest on Python lists: a few dozen members, where per-call numpy overhead would dominate
    ml, fl, zl, ol = members.tolist(), f[members].tolist(), zeta[members].tolist(), oi[members].tolist()
    groups: list[list[int]] = [[0]]  # positions in the member lists, grouped at frequency gaps
    for i in range(1, len(ml)):
        if fl[i] - fl[i - 1] > st.freq_tol * fl[i]:
            groups.append([i])
        else:
            groups[-1].append(i)
    split: list[list[int]] = []
    for g in groups:
        rank, seen = [], {}
        for i in g:  # close modes: rank within each order (g is sorted by frequency)
            rank.append(seen.get(ol[i], 0))
            seen[ol[i]] = rank[-1] + 1
        k = max(seen.values())
        split.extend([g] if k == 1 else ([i for i, r in zip(g, rank, strict=True) if r == q] for q in range(k)))
    n_orders = len(orders) - 1
    modes = []
    for g in split:
        if len(g) < st.min_stable_fraction * n_orders:
            continue
        fg, zg = [fl[i] for i in g], [zl[i] for i in g]
        fm, zm = _median(fg), _median(zg)
        fs, zs = _std(fg), _std(zg)
        dist = [abs(x - fm) / fm + abs(y - zm) for x, y in zip(fg, zg, strict=True)]
        # exact ties are common (even count: the two middle members in f and zeta): the lower frequency
        tie = min(dist) * (1 + 1e-9) + 1e-15
        rep = ml[g[next(i for i, x in enumerate(dist) if x <= tie)]]
        modes.append(IdentifiedMode(fm, zm, fs, zs, _normalize(V[:, rep]), complex(s[rep]), len(g)))
    modes.sort(key=lambda m: m.frequency_hz)
    return modes, phys_s


class StreamingSSI:
    """Sliding-window covariance-driven SSI on running correlation sums.

    Parameters
    ----------
    dt : sample period of the pushed samples [s].
    n_channels : number of sensor channels l.
    window : samples in the sliding window (duration ``window * dt``).
    block_rows : p (the Hankel matrix is ``p l x p l``; lags 1 .. 2p - 1 enter it).
    orders : model orders of the stabilization diagram (default ``range(4, min(p l - l, 32) + 1, 2)``).
    stabilization : :class:`StabilizationSettings`.
    channel_weights : weights of the sensor-metric angle (l,); default 1 for a single channel kind,
        the inverse channel variance otherwise (``kinds`` tells).
    recompute_every : rebuild the sums from the buffer every this many samples (default 10 windows).

    Cost: :meth:`push` ``O(p l^2)``; :meth:`identify` one SVD of ``p l`` plus a small eigenproblem
    per order (the largest part: ~1.2 ms of ~3.3 ms for orders 4..32 and 9 channels, docs/sensors.md).
    """

    def __init__(self, dt: float, n_channels: int, *, window: int = 2000, block_rows: int = 8,
                 orders: Sequence[int] | None = None, stabilization: StabilizationSettings | None = None,
                 channel_weights: np.ndarray | None = None, kinds: Sequence[str] | None = None,
                 recompute_every: int | None = None, min_samples: int | None = None):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive [s], got {dt}")
        for name, val, low in (("n_channels", n_channels, 1), ("block_rows", block_rows, 2), ("window", window, 8)):
            if isinstance(val, bool) or int(val) != val or val < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {val!r}")
        self.dt = float(dt)
        self.l = int(n_channels)
        self.p = int(block_rows)
        self.window = int(window)
        self.max_lag = 2 * self.p
        if self.window <= 2 * self.max_lag:
            raise ValueError(f"window ({window} samples) must exceed 4 x block_rows ({4 * self.p}) samples")
        n_top = min(self.p * self.l - self.l, 32)
        self.orders = np.array(list(orders) if orders is not None else list(range(4, n_top + 1, 2)), dtype=int)
        if len(self.orders) < 2 or self.orders.min() < 1 or self.orders.max() > self.p * self.l - self.l:
            raise ValueError(f"orders must hold >= 2 values in 1..{self.p * self.l - self.l} (p l - l), "
                             f"got {list(self.orders)}")
        self.settings = stabilization or StabilizationSettings()
        if channel_weights is not None:
            w = np.asarray(channel_weights, float)
            if w.shape != (self.l,) or np.any(w < 0) or not np.all(np.isfinite(w)):
                raise ValueError(f"channel_weights must be ({self.l},) finite and >= 0")
            self.channel_weights: np.ndarray | None = w
        else:
            self.channel_weights = None
        self.mixed_kinds = kinds is not None and len(set(kinds)) > 1
        self.recompute_every = int(recompute_every or 10 * self.window)
        self.min_samples = int(min_samples or self.window)
        if not 2 * self.max_lag < self.min_samples <= self.window:
            raise ValueError(f"min_samples must be in ({2 * self.max_lag}, window]")
        self.recomputations = 0
        self.reset()

    # --- state ---------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget all samples (after a gap, a change of rate or of the layout)."""
        # Each sample is stored twice (slots j and j + window) so that any run of up to ``window``
        # consecutive samples is a contiguous slice (no modulo gathers).
        self._buf = np.zeros((2 * self.window, self.l))
        self._head = 0
        self._count = 0
        self._R = np.zeros((self.max_lag + 1, self.l, self.l))
        self._since = 0
        self._pending: list[np.ndarray] = []  # pushed samples not yet in the sums (see push)

    @property
    def n_samples(self) -> int:
        return min(self._count + len(self._pending), self.window)

    @property
    def ready(self) -> bool:
        return self.n_samples >= self.min_samples

    @property
    def window_seconds(self) -> float:
        return self.window * self.dt

    def _rows(self, start: int, stop: int) -> np.ndarray:
        """Buffered samples ``start:stop`` counted from the oldest (a view)."""
        base = (self._head - self._count) % self.window
        return self._buf[base + start : base + stop]

    def correlations(self) -> np.ndarray:
        """Unbiased correlation estimates ``R_i / (N - i)`` (2p + 1, l, l), lag 0 first."""
        self._flush()
        N = self._count
        counts = np.maximum(N - np.arange(self.max_lag + 1), 1)
        return self._R / counts[:, None, None]

    # --- input ---------------------------------------------------------------------------

    def push(self, y: np.ndarray) -> None:
        """Add one sample (l,) [SI per channel]; ValueError on wrong shape or non-finite values (no change).

        The sample's products enter the sums with the next :data:`PENDING_BLOCK` - 1 pushes, or
        when the sums are read (:meth:`correlations`, :meth:`identify`), as one :meth:`extend`
        block: the same sums, with numpy's per-call overhead paid once per block, not per sample.
        """
        y = np.array(y, dtype=float)  # a copy: the caller may reuse its array
        if y.shape != (self.l,):
            raise ValueError(f"sample must have shape ({self.l},), got {y.shape}")
        if not np.isfinite(y).all():
            raise ValueError("sample contains NaN or inf")
        self._pending.append(y)
        if len(self._pending) >= PENDING_BLOCK:
            self._flush()

    def _flush(self) -> None:
        if self._pending:
            Y = np.array(self._pending)
            self._pending = []
            self._extend(Y)

    def extend(self, Y: np.ndarray) -> None:
        """Add a block of samples (k, l) in time order (vectorized; the same sums as repeated :meth:`push`)."""
        Y = np.asarray(Y, dtype=float)
        if Y.ndim != 2 or Y.shape[1] != self.l:
            raise ValueError(f"sample block must have shape (k, {self.l}), got {Y.shape}")
        if not np.isfinite(Y).all():
            raise ValueError("sample block contains NaN or inf")
        self._flush()
        self._extend(Y)

    def _extend(self, Y: np.ndarray) -> None:
        b = len(Y)
        if b == 0:
            return
        if b >= self.window:
            self._buf[: self.window] = self._buf[self.window :] = Y[-self.window :]
            self._head, self._count = 0, self.window
            self.recompute()
            return
        L, c = self.max_lag, self._count
        r = max(0, c + b - self.window)  # samples leaving
        R = self._R
        if r:  # pairs (j + i, j) with j leaving, j + i in the old buffer
            Eo = self._rows(0, min(r + L, c))
            for i in range(L + 1):
                ri = min(r, c - i)
                if ri > 0:
                    R[i] -= Eo[i : i + ri].T @ Eo[:ri]
        # pairs (m, m - i) with m new, m - i staying: the new block and the L newest staying samples
        t0 = max(r, c - L)
        En = np.vstack([self._rows(t0, c), Y])
        for i in range(L + 1):
            lo = max(c, r + i) - t0
            if lo < len(En):
                R[i] += En[lo:].T @ En[lo - i : len(En) - i]
        slots = (self._head + np.arange(b)) % self.window  # ring positions, each sample stored twice
        self._buf[slots] = Y
        self._buf[slots + self.window] = Y
        self._head, self._count = (self._head + b) % self.window, c + b - r
        self._tick(b)

    def _tick(self, b: int) -> None:
        self._since += b
        if self._since >= self.recompute_every:
            self.recompute()

    def recompute(self) -> None:
        """Rebuild the correlation sums exactly from the buffer (``O(N p l^2)``)."""
        self._flush()
        Z = self._rows(0, self._count)
        N = len(Z)
        for i in range(self.max_lag + 1):
            self._R[i] = Z[i:].T @ Z[: N - i] if i < N else 0.0
        self._since = 0
        self.recomputations += 1

    # --- identification ------------------------------------------------------------------

    def identify(self) -> SSIResult:
        """Modes of the current window; :class:`NotReady` until ``min_samples`` samples are in."""
        if not self.ready:
            raise NotReady(f"{self.n_samples} of {self.min_samples} samples in the window")
        return identify_from_correlations(self.correlations(), self.p, self.orders, self.dt, self.settings,
                                          self.angle_weights(), self._count)

    def angle_weights(self) -> np.ndarray | None:
        """Channel weights of the sensor-metric angle: given, inverse channel variances (mixed kinds) or None."""
        if self.channel_weights is not None:
            return self.channel_weights
        if self.mixed_kinds:
            var = np.diagonal(self.correlations()[0]).copy()
            return 1.0 / np.maximum(var, 1e-300)
        return None


def identify_from_correlations(R: np.ndarray, p: int, orders: Sequence[int], dt: float,
                               settings: StabilizationSettings | None = None,
                               angle_weights: np.ndarray | None = None, n_samples: int = 0) -> SSIResult:
    """SSI-cov from correlation estimates R (>= 2p, l, l): channel scaling, Hankel SVD, poles per order, selection."""
    st = settings or StabilizationSettings()
    l = R.shape[1]
    d = np.sqrt(np.maximum(np.diagonal(R[0]).copy(), 1e-300))
    Rs = R / d[None, :, None] / d[None, None, :]
    H = hankel_from_correlations(Rs, p)
    poles, sv = ssi_poles(H, l, orders, dt, channel_scale=d)  # shapes back in SI channel units
    modes, phys = select_modes(orders, poles, dt, st)
    angle = sensor_angle(modes[0].shape, modes[1].shape, angle_weights) if len(modes) >= 2 else None
    return SSIResult(modes, np.asarray(orders), phys, sv, n_samples, dt, angle)


def batch_ssi(Y: np.ndarray, dt: float, block_rows: int = 8, orders: Sequence[int] | None = None,
              settings: StabilizationSettings | None = None) -> SSIResult:
    """SSI-cov of a whole record (k, l) (the reference the streaming form reproduces)."""
    est = StreamingSSI(dt, Y.shape[1], window=len(Y), block_rows=block_rows, orders=orders, stabilization=settings)
    est.extend(Y)
    return est.identify()


# ------------------------------------------------------------------------------------ angles


def sensor_angle(psi1: np.ndarray, psi2: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Orientation angle [deg] of two channel shapes in the (weighted) Euclidean channel metric."""
    return orientation_angle(psi1, psi2, weights)


def model_sensor_angle(sm: SensorModel, s: np.ndarray, shapes: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Sensor-metric angle of two model modes (eigenvalues ``s`` (2,), shapes W (n_dof, 2)) as the layout sees them."""
    psi = sm.modal_rows(shapes, s)
    return orientation_angle(psi[:, 0], psi[:, 1], weights)


@dataclass
class ModalProjection:
    """SEREP-like expansion of channel shapes on the first ``r`` in-vacuo modes (see the module docstring).

    ``Phi`` (n_dof, r) mass-normalized in-vacuo modes, ``sensors`` the layout on the same model.
    """

    sensors: SensorModel
    Phi: np.ndarray
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        r, l = self.Phi.shape[1], self.sensors.n_channels
        if r > l:
            raise ValueError(f"a projection on {r} modes needs at least {r} channels, the layout has {l}")
        sv = np.linalg.svd(self.sensors.rows @ self.Phi, compute_uv=False)
        self.condition = float(sv[0] / max(sv[-1], 1e-300))

    def coordinates(self, psi: np.ndarray, s: complex) -> tuple[np.ndarray, float]:
        """Modal coordinates q (r,) of a channel shape ``psi`` (l,) at eigenvalue ``s``; relative fit residual."""
        A = self.sensors.modal_rows(self.Phi, np.full(self.Phi.shape[1], s))
        q, *_ = np.linalg.lstsq(A, psi, rcond=None)
        res = float(np.linalg.norm(A @ q - psi) / max(np.linalg.norm(psi), 1e-300))
        return q, res

    def expand(self, psi: np.ndarray, s: complex) -> np.ndarray:
        """Full-field estimate ``W = Phi q`` (n_dof,) of a channel shape."""
        return self.Phi @ self.coordinates(psi, s)[0]

    def angle(self, m1: IdentifiedMode, m2: IdentifiedMode) -> tuple[float, float]:
        """Mass-metric angle [deg] of two identified modes' expansions, and the larger fit residual."""
        q1, r1 = self.coordinates(m1.shape, m1.s)
        q2, r2 = self.coordinates(m2.shape, m2.s)
        return orientation_angle(q1, q2), max(r1, r2)


@dataclass(frozen=True)
class ModePairEstimate:
    """The pair of identified modes the monitor tracks, and its angles [deg] (see :func:`select_pair`)."""

    first: IdentifiedMode
    second: IdentifiedMode
    angle_sensor_deg: float
    angle_serep_deg: float | None
    serep_residual: float | None

    @property
    def frequencies_hz(self) -> tuple[float, float]:
        return (self.first.frequency_hz, self.second.frequency_hz)

    @property
    def damping_ratios(self) -> tuple[float, float]:
        return (self.first.damping_ratio, self.second.damping_ratio)

    @property
    def damping_std(self) -> tuple[float, float]:
        """Scatter of the damping ratios over the model orders (the confidence measure)."""
        return (self.first.damping_std, self.second.damping_std)


def select_pair(result: SSIResult, projection: ModalProjection | None = None, *, min_damping: float = -0.05,
                degenerate_tolerance: float = 0.03, weights: np.ndarray | None = None) -> ModePairEstimate | None:
    """The two lowest identified modes with damping ratio above ``min_damping`` (None if fewer than two).

    As the full-state data estimator does: of second-mode candidates within
    ``degenerate_tolerance`` (relative frequency) of the lowest second mode, the one least
    orthogonal to mode 1 at the sensors is taken (which of a near-degenerate pair is "lower" is
    within the identification noise; the flutter partner is the coupled one). ``projection`` adds
    the SEREP angle and its fit residual.
    """
    modes = [m for m in result.modes if m.damping_ratio > min_damping]
    if len(modes) < 2:
        return None
    m1, m2 = modes[0], modes[1]
    angle = sensor_angle(m1.shape, m2.shape, weights)
    for m in modes[2:]:
        if abs(m.frequency_hz - m2.frequency_hz) > degenerate_tolerance * m2.frequency_hz:
            break
        a = sensor_angle(m1.shape, m.shape, weights)
        if a < angle:
            m2, angle = m, a
    serep = resid = None
    if projection is not None:
        serep, resid = projection.angle(m1, m2)
    return ModePairEstimate(m1, m2, angle, serep, resid)


class PairTracker:
    """Follows the monitored pair from one identification to the next (a streaming monitor's memory).

    The first pair is :func:`select_pair`'s. Afterwards each mode of the pair is matched to the
    identified mode nearest in frequency within ``max_jump`` (relative) with MAC >= ``min_mac`` at
    the sensors; a window that misses either mode (a heavily damped mode is not always identified)
    gives None instead of silently pairing the next two modes — which on the square panel are the
    (2,1)/(1,2) neighbours, 3-5 % apart, and would look like a coalescence. After ``max_misses``
    misses in a row the tracker starts over from :func:`select_pair`.
    """

    def __init__(self, projection: ModalProjection | None = None, *, max_jump: float = 0.15, min_mac: float = 0.5,
                 max_misses: int = 5, min_damping: float = -0.05, weights: np.ndarray | None = None):
        if not 0 < max_jump < 1 or not 0 <= min_mac <= 1 or max_misses < 1:
            raise ValueError("PairTracker needs 0 < max_jump < 1, 0 <= min_mac <= 1 and max_misses >= 1")
        self.projection, self.max_jump, self.min_mac = projection, float(max_jump), float(min_mac)
        self.max_misses, self.min_damping, self.weights = int(max_misses), float(min_damping), weights
        self.last: ModePairEstimate | None = None
        self.misses = 0
        self.restarts = 0

    def reset(self) -> None:
        self.last, self.misses = None, 0

    def _match(self, modes: list[IdentifiedMode], ref: IdentifiedMode,
               taken: IdentifiedMode | None = None) -> IdentifiedMode | None:
        best, best_df = None, self.max_jump
        for m in modes:
            df = abs(m.frequency_hz / ref.frequency_hz - 1)
            if m is not taken and df <= best_df and mac(m.shape, ref.shape) >= self.min_mac:
                best, best_df = m, df
        return best

    def update(self, result: SSIResult) -> ModePairEstimate | None:
        """The tracked pair in ``result``, or None when this window misses a mode of it."""
        if self.last is None:
            self.last = select_pair(result, self.projection, min_damping=self.min_damping, weights=self.weights)
            return self.last
        modes = [m for m in result.modes if m.damping_ratio > self.min_damping]
        m1 = self._match(modes, self.last.first)
        m2 = self._match(modes, self.last.second, taken=m1) if m1 is not None else None
        if m1 is None or m2 is None:
            self.misses += 1
            if self.misses >= self.max_misses:
                self.restarts += 1
                self.reset()
            return None
        self.misses = 0
        if m2.frequency_hz < m1.frequency_hz:
            m1, m2 = m2, m1
        serep = resid = None
        if self.projection is not None:
            serep, resid = self.projection.angle(m1, m2)
        self.last = ModePairEstimate(m1, m2, sensor_angle(m1.shape, m2.shape, self.weights), serep, resid)
        return self.last
