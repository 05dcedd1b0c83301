"""Figures of the mode comparison (headless: matplotlib's Agg backend)."""

from __future__ import annotations

import os

import numpy as np

PAPER_MAE = {1: 0.0024, 2: 0.0049, 3: 0.0028}
"""Paper Sec. III-A: test MAE on phi with 10,000 episodes per mode."""


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def matplotlib_ticker():
    import matplotlib.ticker

    return matplotlib.ticker


def _save(fig, path: str) -> None:
    tmp = os.path.join(os.path.dirname(os.path.abspath(path)), f".tmp-{os.path.basename(path)}")
    fig.savefig(tmp, dpi=130, bbox_inches="tight", format=os.path.splitext(path)[1][1:])
    os.replace(tmp, path)
    _pyplot().close(fig)


def error_distribution(errors: np.ndarray, path: str, title: str) -> None:
    """Histogram of signed errors phi_pred - phi_true on the test split."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.4))
    ax.hist(errors, bins=40, color="tab:blue", alpha=0.85)
    ax.axvline(0, color="k", lw=0.8)
    mae, rmse = np.abs(errors).mean(), np.sqrt((errors**2).mean())
    ax.set(xlabel=r"$\phi_{pred} - \phi_{true}$", ylabel="episodes",
           title=f"{title}\nMAE {mae:.4f}  RMSE {rmse:.4f}  n={len(errors)}")
    _save(fig, path)


def mode_color(m) -> str:
    """Mode 1-3 in C0-C2 everywhere; any other (a designed probe) in C3."""
    return f"C{int(m) - 1}" if str(m) in ("1", "2", "3") else "C3"


def mode_name(m) -> str:
    return f"Mode {m}" if str(m) in ("1", "2", "3") else str(m)


def mode_comparison(errors: dict[int, np.ndarray], path: str) -> None:
    """The paper's Fig. 2: the error distribution of each mode's estimator, shared axes."""
    plt = _pyplot()
    modes = sorted(errors, key=str)
    fig, axes = plt.subplots(1, len(modes), figsize=(4.2 * len(modes), 3.4), sharex=True, sharey=True)
    axes = np.atleast_1d(axes)
    span = max(float(np.abs(e).max()) for e in errors.values()) or 1e-3
    bins = np.linspace(-span, span, 41)
    for ax, m, letter in zip(axes, modes, "abcdef", strict=False):
        e = errors[m]
        ax.hist(e, bins=bins, color=mode_color(m), alpha=0.85)
        ax.axvline(0, color="k", lw=0.8)
        paper = f" (paper {PAPER_MAE[m]:.4f})" if m in PAPER_MAE else ""
        ax.set_title(f"({letter}) {mode_name(m)}: MAE {np.abs(e).mean():.4f}{paper}", fontsize=10)
        ax.set_xlabel(r"$\phi_{pred} - \phi_{true}$")
    axes[0].set_ylabel("test episodes")
    _save(fig, path)


def learning_curves(sizes: dict[int, list[tuple[int, float]]], path: str) -> None:
    """Test MAE against training-set size, one line per mode, log-log."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for m in sorted(sizes, key=str):
        n, mae = zip(*sorted(sizes[m]), strict=True)
        ax.plot(n, mae, "o-", color=mode_color(m), label=mode_name(m))
        if m in PAPER_MAE:
            ax.axhline(PAPER_MAE[m], color=mode_color(m), ls=":", lw=0.8)
    ax.set(xscale="log", yscale="log", xlabel="training episodes", ylabel=r"test MAE on $\phi$",
           title="How many episodes a mode needs (dotted: paper, 8,000 train)")
    ticks = sorted({n for c in sizes.values() for n, _ in c})
    ax.xaxis.set_major_locator(matplotlib_ticker().FixedLocator(ticks))
    ax.xaxis.set_minor_locator(matplotlib_ticker().NullLocator())
    ax.set_xticklabels([str(n) for n in ticks])
    ax.legend()
    _save(fig, path)


def training_curves(rows: list[dict], window: int, path: str, paper: dict) -> None:
    """Fig. 3: moving averages of the estimator's MAE and RMSE on phi over phase-3 episodes,
    each iteration's fresh episodes scored before the estimator learns from them."""
    from mjx_dlo.active import moving_average

    plt = _pyplot()
    episodes = np.array([float(r["episodes"]) for r in rows])
    mae = moving_average(np.array([float(r["mae"]) for r in rows]), window)
    rmse = np.sqrt(moving_average(np.array([float(r["rmse"]) for r in rows]) ** 2, window))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, y, name, key in ((axes[0], mae, "MAE", "mae"), (axes[1], rmse, "RMSE", "rmse")):
        ax.plot(episodes, y, lw=1.5, label="mjx_dlo")
        ax.axhline(paper[key], color="k", ls="--", lw=1, label=f"paper, after {paper['episodes']:,} episodes")
        ax.set_xlabel("phase-3 episodes")
        ax.set_ylabel(f"{name} on $\\phi$ (moving average)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    axes[0].set_title("(a) MAE")
    axes[1].set_title("(b) RMSE")
    _save(fig, path)
    plt.close(fig)


# -- identifiability (mjx_dlo.identifiability) ---------------------------------------------
def crb_vs_stiffness(result: dict, path: str) -> None:
    """The Cramer-Rao bound on phi (std) and the efficient estimator's MAE against E, per mode."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.6, 3.8))
    for m, report in sorted(result["modes"].items()):
        e = [p["stiffness_pa"] for p in report["points"]]
        ax.plot(e, [p["crb_phi"] for p in report["points"]], "o-", color=f"C{int(m) - 1}", label=f"Mode {m}: CRB")
        ax.plot(e, [p["expected_mae_bound"] for p in report["points"]], ":", color=f"C{int(m) - 1}", lw=1,
                label=f"Mode {m}: " + r"$\sqrt{2/\pi}$ CRB (MAE)")
    ax.set(xscale="log", yscale="log", xlabel="bending stiffness E [Pa]", ylabel=r"bound on $\phi$",
           title=f"Cramer-Rao bound, node noise {result['sigma_m'] * 1e3:g} mm ({result['method']})")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    _save(fig, path)


def information_vs_time(result: dict, path: str) -> None:
    """Per mode: each record's share of the Fisher information (top) and the bound of an
    episode stopped at t (bottom), one line per stiffness, the probe's phases marked."""
    plt = _pyplot()
    modes = sorted(result["modes"])
    t = np.asarray(result["times_s"])
    fig, axes = plt.subplots(2, len(modes), figsize=(4.4 * len(modes), 6), sharex=True, squeeze=False)
    cmap = plt.get_cmap("viridis")
    for col, m in enumerate(modes):
        top, bottom = axes[0, col], axes[1, col]
        for p in result["modes"][m]["points"]:
            info = np.asarray(p["information_per_step"])
            color = cmap(p["phi"])
            top.plot(t, info / info.sum(), color=color, lw=1)
            crb = np.array([np.nan if c is None else c for c in p["cumulative_crb"]])
            bottom.plot(t, crb, color=color, lw=1, label=f"E {p['stiffness_pa']:.0e}")
        for ax in (top, bottom):
            for name, (t0, t1) in result["phases_s"].items():
                ax.axvline(t0, color="k", lw=0.5, alpha=0.4)
                if ax is top:
                    ax.text((t0 + min(t1, t[-1])) / 2, 1.0, name, transform=ax.get_xaxis_transform(),
                            ha="center", va="bottom", fontsize=7)
            ax.grid(alpha=0.3)
        top.set_title(f"Mode {m}", pad=14)
        top.set_ylabel("share of the information per record")
        bottom.set(yscale="log", xlabel="t [s]", ylabel=r"CRB on $\phi$ of the episode up to t")
    axes[1, -1].legend(fontsize=6)
    _save(fig, path)


def jvp_vs_fd(result: dict, path: str) -> None:
    """Per mode, |S_jvp - S_fd| / |S_fd| per record, one line per stiffness."""
    plt = _pyplot()
    modes = sorted(result["modes"])
    t = np.asarray(result["times_s"])
    fig, axes = plt.subplots(1, len(modes), figsize=(4.4 * len(modes), 3.4), squeeze=False, sharey=True)
    cmap = plt.get_cmap("viridis")
    for ax, m in zip(axes[0], modes, strict=True):
        for p in result["modes"][m]["points"]:
            rel = np.array([np.nan if r is None else r for r in p["jvp_vs_fd"]["relative_per_step"]])
            ax.plot(t, rel, color=cmap(p["phi"]), lw=1)
        for t0, _ in result["phases_s"].values():
            ax.axvline(t0, color="k", lw=0.5, alpha=0.4)
        ax.set(yscale="log", xlabel="t [s]", title=f"Mode {m}")
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].set_ylabel(r"$|S_{jvp} - S_{fd}| / |S_{fd}|$ per record")
    _save(fig, path)


def mae_vs_noise(rows: list[dict], path: str) -> None:
    """Robustness: MAE on phi against node noise, one line per estimator and number of
    missing nodes (`identify.robustness`)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.6, 3.8))
    lines: dict[tuple[str, int], list[tuple[float, float]]] = {}
    for r in rows:
        lines.setdefault((r["estimator"], r["missing"]), []).append((r["noise_mm"], r["mae_phi"]))
    names = sorted({name for name, _ in lines})
    styles = ["-", "--", ":", "-."]
    missing = sorted({k for _, k in lines})
    for (name, k), pts in sorted(lines.items()):
        x, y = zip(*sorted(pts), strict=True)
        ax.plot(x, y, marker="o", color=f"C{names.index(name)}", ls=styles[missing.index(k) % len(styles)],
                label=f"{name}, {k} missing")
    ax.set(yscale="log", xlabel="node noise sigma [mm]", ylabel=r"MAE on $\phi$",
           title="Estimators under tracking noise and occlusion")
    ax.legend(fontsize=7)
    _save(fig, path)


def design_probe(result: dict, search: dict, path: str) -> None:
    """The designed probe (`mjx_dlo.design`): (a) its Cramer-Rao bound against stiffness
    beside modes 1-3, (b) every candidate's worst-case bound by search round."""
    plt = _pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 3.8))
    e = 10.0 ** (4.0 + 2.0 * np.asarray(result["phi_grid"]))
    for name, crb in sorted(result["crb_phi"].items(), key=lambda kv: str(kv[0])):
        if crb:
            left.plot(e, crb, "o-", color=mode_color(name), label=mode_name(name))
    left.set(xscale="log", yscale="log", xlabel="bending stiffness E [Pa]", ylabel=r"CRB on $\phi$ (std)",
             title=f"(a) bound at node noise {result['sigma_m'] * 1e3:g} mm ({result['engine']})")
    left.grid(alpha=0.3, which="both")
    left.legend(fontsize=8)
    for rnd in search["rounds"]:
        worst = [1.0 / np.sqrt(c["worst_information"]) for c in rnd["candidates"]
                 if c.get("design") and c.get("worst_information")]
        right.scatter(np.full(len(worst), rnd["round"]) + np.linspace(-0.2, 0.2, len(worst)), worst, s=6,
                      color="C3", alpha=0.5)
    for c in search["rounds"][0]["candidates"]:
        if c.get("reference") and c.get("worst_information"):
            right.axhline(1.0 / np.sqrt(c["worst_information"]), color=mode_color(c["reference"]), ls=":",
                          label=f"Mode {c['reference']}")
    right.set(yscale="log", xlabel="search round", ylabel=r"worst-case CRB on $\phi$",
              title="(b) candidates within the limits, by round")
    right.grid(alpha=0.3, which="both")
    right.legend(fontsize=8)
    _save(fig, path)
