"""A one-page picture of an atlas: skin, vessels and trajectory in three orthogonal views."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_us.atlas.pipeline.atlas import AtlasData

_VESSEL_COLOURS = {"radial": "tab:red", "brachial": "tab:purple"}
# (horizontal axis, vertical axis, title) of each view, in the atlas frame.
_VIEWS = ((0, 1, "top (x-y)"), (0, 2, "side (x-z)"), (1, 2, "end (y-z)"))


def WriteReport(atlas: AtlasData, path: str | Path, *, title: str = "atlas",
                max_skin_points: int = 20000, seed: int = 0) -> Path:
    """Draws the atlas to a PNG (matplotlib, Agg backend): three views with the skin cloud in
    grey, vessel centerlines coloured by vessel, trajectory points in black with the
    centerline-to-trajectory correspondences, and the landmarks. Axes in millimetres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(seed)
    skin = atlas.skin_points
    if len(skin) > max_skin_points:
        skin = skin[rng.choice(len(skin), max_skin_points, replace=False)]
    fig, axes = plt.subplots(1, 3, figsize=(18, 5.5), gridspec_kw={"width_ratios": [2.2, 2.2, 1]})
    for ax, (i, j, name) in zip(axes, _VIEWS):
        ax.scatter(skin[:, i] * 1e3, skin[:, j] * 1e3, s=0.2, c="0.75", rasterized=True)
        start = 0
        for vessel, c in atlas.vessels.items():
            col = _VESSEL_COLOURS.get(vessel, "tab:blue")
            r_mm = np.mean(c[:, 3]) * 1e3
            ax.plot(c[:, i] * 1e3, c[:, j] * 1e3, "-", color=col, lw=1.5,
                    label=f"{vessel} centerline (mean r {r_mm:.2f} mm)")
            traj = atlas.trajectory[start:start + len(c)]
            start += len(c)
            for k in range(0, len(c), max(1, len(c) // 25)):
                ax.plot([c[k, i] * 1e3, traj[k, i] * 1e3], [c[k, j] * 1e3, traj[k, j] * 1e3],
                        "-", color="tab:blue", lw=0.5)
        ax.plot(atlas.trajectory[:, i] * 1e3, atlas.trajectory[:, j] * 1e3, ".", ms=1.5,
                color="k", label="template trajectory")
        for lname, p in atlas.landmarks.items():
            ax.plot(p[i] * 1e3, p[j] * 1e3, "o", mfc="none", mec="tab:green", ms=8)
            ax.annotate(lname, (p[i] * 1e3, p[j] * 1e3), color="tab:green", fontsize=8,
                        xytext=(4, 4), textcoords="offset points")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(name)
        ax.set_xlabel("xyz"[i] + " (mm)")
        ax.set_ylabel("xyz"[j] + " (mm)")
    axes[0].legend(loc="upper right", fontsize=7)
    n_pts = len(atlas.skin_points)
    fig.suptitle(f"{title}: {n_pts} skin points, {len(atlas.trajectory)} trajectory points")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
