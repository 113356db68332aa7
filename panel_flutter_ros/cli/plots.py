"""Figures (matplotlib, Agg) for the CLI."""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import matplotlib.tri as mtri
import numpy as np

from ..analysis.flutter import pencil_eigs
from ..model.panel import PanelModel


def mode_field(model: PanelModel, vec: np.ndarray) -> tuple[mtri.Triangulation, np.ndarray]:
    """Triangulation of the planform and the transverse deflection ``w`` of a free-DOF vector.

    Complex vectors are rotated to their largest real part first. Elements that can evaluate
    their shape functions are sampled inside; others show nodal values.
    """
    v = np.asarray(vec)
    if np.iscomplexobj(v):
        k = np.argmax(np.abs(v))
        v = (v * np.exp(-1j * np.angle(v[k]))).real
    full = model.expand(v)
    pts, vals, tris = [], [], []
    asm = model.assembler
    for g, e, ed in zip(model.mesh.groups, asm.elements, asm.dofs.element_dofs, strict=True):
        coords = model.mesh.nodes[g.connectivity]
        local, ltri = getattr(e, "plot_points", lambda: (None, None))()
        if local is None:
            continue
        N, _, _, X, Y = e.evaluate(coords, local)
        w = np.einsum("epi,ei->ep", N, full[ed])
        base = sum(len(p) for p in pts)
        for el in range(len(coords)):
            pts.append(np.column_stack([X[el], Y[el]]))
            vals.append(w[el])
            tris.append(ltri + base + el * len(local))
    if not pts:  # nodal fallback
        wmask = asm.dofs.kind == "w"
        nodes = asm.dofs.node[wmask]
        tri = mtri.Triangulation(model.mesh.nodes[nodes, 0], model.mesh.nodes[nodes, 1])
        return tri, full[wmask]
    P = np.vstack(pts)
    return mtri.Triangulation(P[:, 0], P[:, 1], np.vstack(tris)), np.concatenate(vals)


def draw_mode(ax, model: PanelModel, vec: np.ndarray, title: str) -> None:
    tri, w = mode_field(model, vec)
    w = w / (np.max(np.abs(w)) or 1.0)
    cs = ax.tricontourf(tri, w, levels=np.linspace(-1, 1, 21), cmap="RdBu_r")
    ax.tricontour(tri, w, levels=[0.0], colors="k", linewidths=0.6)
    outline = model.mesh.nodes
    ax.plot(outline[:, 0], outline[:, 1], ",", color="0.4")
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (flow) [m]", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.annotate("", xy=(0.95, 1.02), xytext=(0.75, 1.02), xycoords="axes fraction",
                arrowprops={"arrowstyle": "->", "color": "0.3"})
    return cs


def analysis_figure(model: PanelModel, r: dict[str, Any], path: str) -> None:
    """Frequencies and angle versus the dynamic-pressure parameter, and the first two mode shapes."""
    sw = r["_sweep"]
    name = r["parameter_name"]
    lam_cr = r["lambda_cr"]
    fig = plt.figure(figsize=(12, 7.5), constrained_layout=True)
    gs = fig.add_gridspec(2, 4)
    ax_f = fig.add_subplot(gs[0, :2])
    for j in range(min(4, sw.frequencies_hz.shape[1])):
        ax_f.plot(sw.lam, sw.frequencies_hz[:, j], lw=1.5, label=f"mode {j + 1}")
    ax_f.axvline(lam_cr, color="k", ls="--", lw=1)
    ax_f.text(lam_cr, ax_f.get_ylim()[1], f" {name}_cr = {lam_cr:.2f}", va="top", fontsize=8)
    if r.get("lambda_stability"):
        ax_f.axvline(r["lambda_stability"], color="C3", ls=":", lw=1)
        ax_f.text(r["lambda_stability"], ax_f.get_ylim()[0], f" damped: {r['lambda_stability']:.2f}", va="bottom",
                  fontsize=8, color="C3")
    if r.get("divergence"):
        xd = r["divergence"]["lambda"]
        ax_f.axvline(xd, color="C7", ls="-.", lw=1)
        ax_f.text(xd, ax_f.get_ylim()[1] * 0.9, f" divergence {xd:.4g}", fontsize=8, color="C7")
    ax_f.set_xlabel(f"{name}")
    ax_f.set_ylabel("frequency [Hz] (Re of the merged pair)")
    ax_f.set_title(f"{r['panel']}: frequency coalescence, mesh {r['mesh']} ({r['n_dof']} DOFs)")
    ax_f.legend(fontsize=8)
    ax_f.grid(alpha=0.3)

    ax_a = fig.add_subplot(gs[0, 2:])
    ax_a.plot(sw.lam, sw.angle_deg, "C0", lw=1.8)
    ax_a.axvline(lam_cr, color="k", ls="--", lw=1)
    ax_a.set_ylim(0, 92)
    ax_a.set_xlabel(name)
    ax_a.set_ylabel("orientation angle [deg]")
    ax_a.set_title(f"angle between the two lowest modes ({r['metric']} metric)")
    ax_a.grid(alpha=0.3)

    V0 = pencil_eigs(model, 1e-6 * lam_cr, 4)[1]  # 0+: the flow splits degenerate in-vacuo pairs
    V1 = pencil_eigs(model, 0.98 * lam_cr, 4)[1]
    for k, (vec, title) in enumerate([(V0[:, 0], f"mode 1, {name} = 0+"), (V0[:, 1], f"mode 2, {name} = 0+"),
                                      (V1[:, 0], f"mode 1, {name} = 0.98 cr"),
                                      (V1[:, 1], f"mode 2, {name} = 0.98 cr")]):
        ax = fig.add_subplot(gs[1, k])
        cs = draw_mode(ax, model, vec, title)
    fig.colorbar(cs, ax=ax, shrink=0.8, label="w / max|w|")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def vg_figure(result, path: str, title: str = "") -> None:
    """V-g, V-f and orientation-angle plot of a doublet-lattice p-k solution (``DlmFlutterResult``)."""
    pk = result.pk
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 9.5), sharex=True)
    for j, label in enumerate(pk.labels):
        axes[0].plot(pk.speeds, pk.damping_g[:, j], label=label)
        axes[1].plot(pk.speeds, pk.frequency_hz[:, j], label=label)
    axes[0].axhline(0.0, color="k", lw=0.6)
    lo = np.nanmin(pk.damping_g)
    axes[0].set_ylim(max(lo, -1.0) * 1.05, max(0.15, min(np.nanmax(pk.damping_g), 0.5)))
    axes[0].set_ylabel("damping g = 2 Re p / |Im p|")
    axes[1].set_ylabel("frequency [Hz]")
    axes[0].legend(fontsize=7, ncol=2)
    for pt in pk.points:
        for ax in axes:
            ax.axvline(pt.speed, color="r" if pt.kind == "flutter" else "m", lw=0.8, ls="--")
        axes[1].plot([pt.speed], [pt.frequency_hz], "ro" if pt.kind == "flutter" else "mo")
    if result.angle_deg is not None:
        a, b = result.angle_pair
        axes[2].plot(pk.speeds, result.angle_deg, "k")
        axes[2].set_ylabel(f"angle modes {a + 1}/{b + 1} [deg]")
        axes[2].set_ylim(0, 95)
    else:
        axes[2].text(0.5, 0.5, "no flutter: no orientation angle", ha="center", transform=axes[2].transAxes)
    axes[2].set_xlabel("speed U [m/s]")
    f = result.flutter
    head = f"{title}: DLM {result.settings.n_chord}x{result.settings.n_span} boxes, {result.settings.modes} modes"
    if f is not None:
        head += f"; flutter {f.speed:.2f} m/s, {f.frequency_hz:.2f} Hz"
    fig.suptitle(head, fontsize=10)
    for ax in axes:
        ax.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
