"""Streaming identification vs. batch and vs. independent libraries, side by side in one run.

    python bench/identification.py [--part cost libraries] [--n 128] [--window 2000] [--rank 8] [--lag 10]
                                   [--windows 5] [--lams 250 450]

Part ``cost`` (the streaming DMD of the full-state monitor):
Data: ``n`` states driven by 8 lightly damped oscillators (10..200 Hz) mixed through a random
orthogonal matrix plus small noise, sampled at 2 kHz; the numbers depend little on the content.
Prints one table: per-sample update, per-identification and batch costs, and the
agreement of the streaming result with the batch one. Times are best-of-N (least disturbed by
other load). On a busy 2-core machine multi-threaded OpenBLAS can be many times slower for
these small products; compare with ``OPENBLAS_NUM_THREADS=1``.

Part ``libraries``: the ``ss_square`` panel with the plant's turbulence at ``--lams``, measured by
the default 9-accelerometer layout (acc9) at 5 % noise, 2 kHz, cut into ``--windows`` consecutive
1 s windows. The same windows are identified by

* this package's streaming SSI-cov (:class:`~panel_flutter_ros.monitoring.ssi.StreamingSSI`;
  the time is one ``identify()`` from the running sums; the 200 ``push()`` calls between two
  updates at 10 updates/s are timed separately and reported with it as the whole update),
* koma-python ``koma.oma.covssi`` + ``find_stable_poles`` (covariance SSI, same block rows and orders),
* pyEMA (sdypy-EMA) LSCF on half power spectra (FFT of the positive-lag correlations to the
  strongest channel, exponential window, damping corrected), poles picked nearest the model's,
* pyDMD ``HankelDMD`` on the sensor channels (8 delays, rank 24),
* for the full state: this package's streaming DMD and pyDMD ``DMD`` (rank 12) on the mass-weighted
  states,

and every mode is matched to the model's two lowest modes (nearest frequency). Printed per method:
mean and scatter (std over the windows) of frequency and damping, the MAC of the identified shape
with the model's shape at the sensors, and the best and median time per identification over the
windows (the streaming estimators: one ``identify()`` from the running sums; the per-sample
``push()`` cost, paid as samples arrive, is printed separately, and the ratio to koma is printed
for ``identify()`` alone and for the whole update, ``identify()`` + 200 ``push()``; the libraries:
the whole identification from the window's samples, as they offer no streaming form). All methods
run in one process, so they share the BLAS thread limits, which are printed (set them with
``OPENBLAS_NUM_THREADS``; on a busy 2-core machine 1 is fastest for everything here).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from panel_flutter_ros.monitoring.identification import StreamingDMD, exact_dmd, mass_weighted_transform

DT = 5e-4


def signal(n: int, n_samples: int, seed: int = 0) -> np.ndarray:
    """(n_samples, n) states of 8 damped oscillators mixed by a random orthogonal matrix."""
    rng = np.random.default_rng(seed)
    f = np.linspace(10.0, 200.0, 8)
    zeta = 0.02
    t = np.arange(n_samples) * DT
    # Stationary-ish response: random-phase sum of many short decaying bursts would be nicer;
    # a beating sum of sinusoids with slow random amplitude is enough for timing.
    amp = 1.0 + 0.3 * np.sin(2 * np.pi * 0.7 * t[:, None] + rng.uniform(0, 2 * np.pi, 8))
    ph = rng.uniform(0, 2 * np.pi, 8)
    w = 2 * np.pi * f * np.sqrt(1 - zeta**2)
    q = amp * np.cos(w * t[:, None] + ph)
    qd = -amp * w * np.sin(w * t[:, None] + ph)
    Q = np.linalg.qr(rng.standard_normal((n // 2, n // 2)))[0][:, :8]
    X = np.hstack([q @ Q.T, qd @ Q.T])
    return X + 1e-6 * np.abs(X).max() * rng.standard_normal(X.shape)


def timed(fn, repeats: int) -> float:
    """Best-of-``repeats`` wall time of ``fn()`` [s] (best: least disturbed by other load)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def dmd_cost(args: argparse.Namespace) -> None:
    n, window, rank = args.n, args.window, args.rank

    X = signal(n, args.window + args.samples + args.lag + 1)
    # A mass-like SPD matrix for the weighted transform (the monitor's default path).
    rng = np.random.default_rng(1)
    B = rng.standard_normal((n // 2, n // 2))
    M = B @ B.T / n + np.eye(n // 2)
    tr = mass_weighted_transform(M, 2 * np.pi * 10.0)

    rows: list[tuple[str, float, str]] = []

    def stream(transform, lag: int = 0) -> StreamingDMD:
        kw = {"transform": transform} if transform is not None else {"n": n}
        return StreamingDMD(DT, window=window, rank=rank, lag=lag, **kw)

    for label, transform, lag in (("identity", None, 0), ("mass-weighted", tr, 0),
                                  (f"mass-weighted, lag {args.lag}", tr, args.lag)):
        d = stream(transform, lag)
        d.extend(X[: window + lag + 1])  # fill the window first: every push then slides it
        chunks = np.array_split(X[window + lag + 1 :], 6)

        def push_all(d=d, chunks=chunks):
            for x in chunks.pop():
                d.push(x)

        per_chunk = len(chunks[0])
        per = timed(push_all, len(chunks)) / per_chunk
        rows.append((f"push() per sample ({label})", per * 1e6, "us"))
        if transform is tr:
            e = stream(transform, lag)
            e.extend(X[: window + lag + 1])
            blocks = np.array_split(X[window + lag + 1 :], 6)

            def extend_all(e=e, blocks=blocks):
                blk = blocks.pop()
                for i in range(0, len(blk), 100):
                    e.extend(blk[i : i + 100])

            per_block = len(blocks[0])
            per = timed(extend_all, len(blocks)) / per_block
            rows.append((f"extend() per sample, blocks of 100 ({label})", per * 1e6, "us"))
        rows.append((f"identify() ({label})", timed(d.identify, args.repeats) * 1e3, "ms"))
        if lag == 0 and transform is tr:
            streaming = d
    rows.append(("recompute() from ring buffer (drift guard)", timed(streaming.recompute, args.repeats) * 1e3,
                 "ms"))

    # Batch reference over the same window: snapshot matrix from the buffer + thin SVD DMD.
    def batch():
        Z = streaming.snapshots()
        return exact_dmd(Z[:-1].T, Z[1:].T, rank)

    t_batch = timed(batch, args.repeats)
    rows.append((f"batch SVD exact DMD, same window ({n} x {window})", t_batch * 1e3, "ms"))
    mu_b, _, _ = batch()
    res = streaming.identify()
    s_b = np.log(mu_b) / streaming.dt_eff
    diff = max(np.min(np.abs(s_b - s)) / abs(s) for s in res.eigenvalues)

    print(f"OPENBLAS_NUM_THREADS = {os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")
    print(f"StreamingDMD cost: n = {n}, window = {window} pairs ({window * DT:.2f} s at {1 / DT:.0f} Hz), "
          f"rank = {rank}")
    width = max(len(r[0]) for r in rows)
    print(f"{'operation':<{width}}  {'time':>10}")
    print("-" * (width + 12))
    for name, value, unit in rows:
        print(f"{name:<{width}}  {value:8.3f} {unit}")
    value = {k: v for k, v, _ in rows}
    t_push = value["push() per sample (mass-weighted)"] * 1e-6
    t_id = value["identify() (mass-weighted)"] * 1e-3
    print("-" * (width + 12))
    load = 100 * (2000 * t_push + 20 * t_id)
    print(f"streaming at 2 kHz with 20 identifications/s: {load:.1f} % of one core; "
          f"batch SVD at 20/s: {100 * 20 * t_batch:.0f} %")
    print(f"max relative eigenvalue difference streaming vs batch: {diff:.1e}")


# ------------------------------------------------------------------------------------ libraries


def _panel_windows(lam: float, n_windows: int, seed: int = 0) -> dict:
    """Simulated record at ``lam`` (plant turbulence), acc9 channels at 5 % noise, and the model's two lowest modes."""
    from panel_flutter_ros.analysis.orientation import lowest_state_modes
    from panel_flutter_ros.analysis.statespace import state_matrices
    from panel_flutter_ros.model.panel import PanelModel
    from panel_flutter_ros.model.sensors import sensor_matrices
    from panel_flutter_ros.sim.sensors import measure, sensor_output, simulate
    from panel_flutter_ros.sim.turbulence import Turbulence, disturbance_matrix

    model = PanelModel.from_file("ss_square")
    sm = sensor_matrices(model, "acc9")
    F = disturbance_matrix(model, 4)
    turb = Turbulence(4, 400.0, DT / 5, seed)
    E = np.zeros((model.n_dof, 0))
    rec = simulate(model, lam, E, F, turb.block, 1000 + 2000 * n_windows, DT, 5, intensity=5.0)
    meas = measure(sm, sensor_output(model, sm, lam, E, F), rec.x, 1 / DT, D=rec.d, noise_fraction=0.05, seed=1)
    pair = lowest_state_modes(state_matrices(model, lam)[0])
    return {"model": model, "sensors": sm, "x": rec.x[1000:], "y": meas.y[1000:], "pair": pair,
            "psi": sm.modal_rows(pair.shapes, pair.s)}


def _match(f_model: np.ndarray, s: np.ndarray, shapes: np.ndarray | None) -> list[tuple[float, float, np.ndarray]]:
    """For each model frequency the identified pole (continuous eigenvalue) nearest in frequency."""
    out = []
    f = np.abs(s) / (2 * np.pi)
    for fm in f_model:
        if len(s) == 0:
            out.append((np.nan, np.nan, None))
            continue
        j = int(np.argmin(np.abs(f - fm)))
        out.append((float(f[j]), float(-s[j].real / abs(s[j])), None if shapes is None else shapes[:, j]))
    return out


def _mac(a: np.ndarray | None, b: np.ndarray) -> float:
    if a is None:
        return np.nan
    return float(abs(np.vdot(a, b)) ** 2 / (np.vdot(a, a).real * np.vdot(b, b).real))


def _osc(s: np.ndarray, V: np.ndarray | None, max_damping: float = 0.45) -> tuple[np.ndarray, np.ndarray | None]:
    z = -s.real / np.maximum(np.abs(s), 1e-300)
    keep = (s.imag > 0) & (z < max_damping) & (z > -0.05)
    return s[keep], None if V is None else V[:, keep]


PUSH_TIMES: list[float] = []


def _ours_ssi(Y: np.ndarray, f_model: np.ndarray) -> tuple[list, float]:
    from panel_flutter_ros.monitoring.ssi import StreamingSSI

    est = StreamingSSI(DT, Y.shape[1], window=len(Y))
    est.extend(Y[:-200])
    t0 = time.perf_counter()
    for y in Y[-200:]:  # the samples between two updates at 10/s
        est.push(y)
    t_push = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = est.identify()
    dt = time.perf_counter() - t0
    PUSH_TIMES.append(t_push)
    s = np.array([m.s for m in res.modes])
    shapes = np.column_stack([m.shape for m in res.modes]) if res.modes else None
    got = _match(f_model, s, shapes)
    # report the stabilized (median) frequency/damping of the matched modes
    for k, (fk, _, _) in enumerate(got):
        if np.isfinite(fk):
            m = min(res.modes, key=lambda mm: abs(mm.frequency_hz - fk))
            got[k] = (m.frequency_hz, m.damping_ratio, m.shape)
    return got, dt


def _koma(Y: np.ndarray, f_model: np.ndarray) -> tuple[list, float]:
    import contextlib
    import io

    from koma import oma

    from panel_flutter_ros.monitoring.ssi import StreamingSSI

    orders = [int(o) for o in StreamingSSI(DT, Y.shape[1], window=len(Y)).orders]  # the same model orders
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        lam, phi, ords = oma.covssi(Y, 1 / DT, 8, orders, showinfo=False)
        lam_s, phi_s, _, _ = oma.find_stable_poles(lam, phi, ords, 2, stabcrit={"freq": 0.03, "damping": 0.1,
                                                                                  "mac": 0.1},
                                                   valid_range={"freq": [0, np.inf], "damping": [0, 0.45]})
    dt = time.perf_counter() - t0
    s = np.asarray(lam_s)
    # koma returns eigenvalues with either sign of Im (conjugates discarded); fold to Im > 0
    phi_s = np.asarray(phi_s)
    flip = s.imag < 0
    s = np.where(flip, s.conj(), s)
    phi_s = np.where(flip[None], phi_s.conj(), phi_s)
    s, phi_s = _osc(s, phi_s)
    got = []
    f = np.abs(s) / (2 * np.pi)
    for fm in f_model:  # median over the stable poles near the model frequency (as a stabilization diagram)
        near = np.flatnonzero(np.abs(f - fm) < 0.015 * fm)  # the (1,2)/(2,1) pair is ~3 % apart
        if len(near) == 0:
            got.append((np.nan, np.nan, None))
            continue
        fz = -s[near].real / np.abs(s[near])
        j = near[int(np.argmin(np.abs(f[near] - np.median(f[near]))))]
        got.append((float(np.median(f[near])), float(np.median(fz)), phi_s[:, j]))
    return got, dt


def _pyema(Y: np.ndarray, f_model: np.ndarray) -> tuple[list, float]:
    import contextlib
    import io
    import warnings

    import pyEMA

    t0 = time.perf_counter()
    N = len(Y)
    L = 256
    ref = int(np.argmax(Y.var(axis=0)))
    nfft = 2 * N
    Fy = np.fft.rfft(Y, n=nfft, axis=0)
    R = np.fft.irfft(Fy * Fy[:, ref : ref + 1].conj(), n=nfft, axis=0)[:L] / (N - np.arange(L))[:, None]
    beta = np.log(100.0) / (L * DT)  # exponential window: e^(-beta t) down to 1 % at the last lag
    Rw = R * np.exp(-beta * np.arange(L) * DT)[:, None]
    G = np.fft.rfft(Rw, n=2 * L, axis=0).T  # half power spectra (l, n_f)
    freq = np.fft.rfftfreq(2 * L, DT)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()), \
            contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        mdl = pyEMA.Model(frf=G, freq=freq, lower=50.0, upper=950.0, pol_order_high=40, frf_form="receptance")
        mdl.get_poles(show_progress=False)
        mdl.select_closest_poles(list(f_model), f_window=40)
        _, A = mdl.get_constants(whose_poles="own")
    dt = time.perf_counter() - t0
    got = []
    for k in range(len(f_model)):
        fn, xi = float(mdl.nat_freq[k]), float(mdl.nat_xi[k])
        xi -= beta / (2 * np.pi * fn)  # undo the exponential window's added damping
        got.append((fn, xi, A[:, k]))
    return got, dt


def _pydmd_hankel(Y: np.ndarray, f_model: np.ndarray) -> tuple[list, float]:
    import warnings

    from pydmd import HankelDMD

    d = 8
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dmd = HankelDMD(svd_rank=24, d=d, exact=True)
        dmd.fit(Y.T)
    s = np.log(dmd.eigs.astype(complex)) / DT
    modes = dmd.modes[: Y.shape[1]]  # the first delay block: shapes at the channels
    dt = time.perf_counter() - t0
    s, modes = _osc(s, modes)
    return _match(f_model, s, modes), dt


def _dmd_full(X: np.ndarray, model, f_model: np.ndarray) -> tuple[list, float, list, float]:
    import warnings

    from pydmd import DMD

    omega1 = float(model.lowest_modes(1)[0][0])
    tr = mass_weighted_transform(model.M, omega1)
    Z = tr.forward(X)
    d = StreamingDMD(DT, transform=tr, window=len(X) - 1, rank=12, max_damping=0.45)
    d.extend(X[:-200])
    for x in X[-200:]:
        d.push(x)
    t0 = time.perf_counter()
    r = d.identify()
    t_ours = time.perf_counter() - t0
    ours = _match(f_model, *(_osc(r.s, None)[0], None))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        p = DMD(svd_rank=12, exact=True)
        p.fit(Z.T)
    t_lib = time.perf_counter() - t0
    s = np.log(p.eigs.astype(complex)) / DT
    lib = _match(f_model, _osc(s, None)[0], None)
    return ours, t_ours, lib, t_lib


def blas_threads() -> str:
    """The BLAS libraries loaded and their thread counts (every method here shares them)."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return f"OPENBLAS_NUM_THREADS = {os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}"
    pools = [f"{p['internal_api']} {p.get('version', '')} ({p['num_threads']} threads)" for p in threadpool_info()
             if p.get("user_api") == "blas"]
    return (f"OPENBLAS_NUM_THREADS = {os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}; BLAS: "
            + ", ".join(pools))


def libraries(args: argparse.Namespace) -> None:
    missing: set[str] = set()
    methods = ["streaming SSI-cov (this package)", "koma-python covssi", "pyEMA LSCF (half spectra)",
               "pyDMD HankelDMD (sensors)", "streaming DMD, full state (this package)", "pyDMD DMD, full state"]
    for lam in args.lams:
        data = _panel_windows(lam, args.windows)
        pair = data["pair"]
        f_model, z_model = pair.frequencies_hz, pair.damping_ratios
        per: dict[str, list] = {m: [] for m in methods}
        times: dict[str, list] = {m: [] for m in methods}
        for w in range(args.windows):
            Y = data["y"][2000 * w : 2000 * (w + 1)]
            X = data["x"][2000 * w : 2000 * (w + 1)]
            for name, fn in ((methods[0], _ours_ssi), (methods[1], _koma), (methods[2], _pyema),
                             (methods[3], _pydmd_hankel)):
                try:
                    got, t = fn(Y, f_model)
                except ImportError as exc:  # the comparison libraries are the `bench` extra
                    missing.add(f"{name}: {exc.name} not installed (pip install -e .[bench])")
                    got, t = [(np.nan, np.nan, None)] * 2, np.nan
                per[name].append(got)
                times[name].append(t)
            try:
                o, to, lib, tl = _dmd_full(X, data["model"], f_model)
            except ImportError as exc:
                missing.add(f"{methods[5]}: {exc.name} not installed (pip install -e .[bench])")
                o = lib = [(np.nan, np.nan, None)] * 2
                to = tl = np.nan
            per[methods[4]].append(o)
            times[methods[4]].append(to)
            per[methods[5]].append(lib)
            times[methods[5]].append(tl)
        print(f"\nlambda = {lam:g}: model modes {f_model[0]:.2f} Hz (zeta {z_model[0]:.4f}), "
              f"{f_model[1]:.2f} Hz (zeta {z_model[1]:.4f}); acc9, 5 % noise, {args.windows} windows of 1 s")
        print("| method | f1 [Hz] mean ± std | zeta1 | f2 [Hz] | zeta2 | MAC1, MAC2 | found "
              "| time / identification, best (median) [ms] |")
        print("|---|---|---|---|---|---|---|---|")
        for name in methods:
            cells = []
            found = 0
            for k in range(2):
                fk = np.array([g[k][0] for g in per[name]])
                zk = np.array([g[k][1] for g in per[name]])
                ok = np.isfinite(fk) & (np.abs(fk / f_model[k] - 1) < 0.05)
                found += int(ok.sum())
                cells.append(f"{np.mean(fk[ok]):.2f} ± {np.std(fk[ok]):.2f}" if ok.any() else "—")
                cells.append(f"{np.mean(zk[ok]):.4f} ± {np.std(zk[ok]):.4f}" if ok.any() else "—")
            macs = []
            for k in range(2):
                v = [_mac(g[k][2], data["psi"][:, k]) for g in per[name]]
                v = [x for x in v if np.isfinite(x)]
                macs.append(f"{np.median(v):.3f}" if v else "—")
            print(f"| {name} | {cells[0]} | {cells[1]} | {cells[2]} | {cells[3]} | {', '.join(macs)} | "
                  f"{found}/{2 * args.windows} | {1e3 * np.min(times[name]):.2f} "
                  f"({1e3 * np.median(times[name]):.2f}) |")
        print(f"streaming SSI push(): {1e6 * np.median(PUSH_TIMES) / 200:.1f} us per sample (median over windows); "
              f"ratio of best times koma / streaming SSI: "
              f"{np.min(times[methods[1]]) / np.min(times[methods[0]]):.1f}, pyEMA / streaming SSI: "
              f"{np.min(times[methods[2]]) / np.min(times[methods[0]]):.1f}, pyDMD DMD / streaming DMD: "
              f"{np.min(times[methods[5]]) / np.min(times[methods[4]]):.1f}")
        upd = [t + p for t, p in zip(times[methods[0]], PUSH_TIMES, strict=True)]
        print(f"streaming SSI whole update (identify() + 200 push()): {1e3 * np.min(upd):.2f} "
              f"({1e3 * np.median(upd):.2f}) ms best (median); ratio of best times koma / whole update: "
              f"{np.min(times[methods[1]]) / np.min(upd):.1f}")
        PUSH_TIMES.clear()
    print(f"\nthreads (all methods, one process): {blas_threads()}")
    for m in sorted(missing):
        print(f"skipped {m}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", nargs="+", default=["cost", "libraries"], choices=["cost", "libraries"])
    ap.add_argument("--n", type=int, default=128, help="cost: state dimension (2 n_dof)")
    ap.add_argument("--window", type=int, default=2000, help="cost: snapshot pairs in the window")
    ap.add_argument("--rank", type=int, default=8)
    ap.add_argument("--lag", type=int, default=10, help="cost: lag of the instrumental-variable variant")
    ap.add_argument("--samples", type=int, default=6000, help="cost: samples pushed one at a time")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--windows", type=int, default=5, help="libraries: 1 s windows per dynamic pressure")
    ap.add_argument("--lams", type=float, nargs="+", default=[250.0, 450.0], help="libraries: dynamic pressures")
    args = ap.parse_args()
    if "cost" in args.part:
        dmd_cost(args)
    if "libraries" in args.part:
        libraries(args)


if __name__ == "__main__":
    main()
