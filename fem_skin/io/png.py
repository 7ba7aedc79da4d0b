"""PNG renders of a surface: what a render can be coloured by (``FIELDS``, the one list the scene
schema and the frame renders both read), Lambert shading, axes fitted to the points, and the
drawing itself. matplotlib is imported when a picture is drawn, never at import.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

# png_field → (effect that owns the field, the Function's name, colour-bar label). Scene lengths
# and moduli carry the scene's own units, so the labels name the unit by what it is measured in.
FIELDS = {
    "displacement": (None, "displacement", "|u|, displacement magnitude [scene length unit]"),
    "J": ("elasticity", "J", "J, volume (membranes: area) ratio [-]"),
    "energy_density": ("elasticity", "energy_density", "energy density J_r Ψ [unit of youngs_modulus]"),
    "von_mises": ("elasticity", "von_mises", "von Mises stress of σ [unit of youngs_modulus]"),
    "activation": ("activation", "activation", "activation a [-]"),
    "spring_offset": ("skin", "normal_offset", "skin offset along the kinematic normal [scene length unit]"),
}


def pyplot():
    """matplotlib.pyplot on the file-only Agg backend, chosen when a figure is first drawn (every
    PNG of the runtime, the demo, the bench and the studies goes through here), so importing
    fem_skin never changes matplotlib's global backend and no display is ever needed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def lambert(tri: np.ndarray, ambient: float) -> np.ndarray:
    """Per-triangle brightness in [ambient, 1] from a fixed light (two-sided: |n·l|)."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return ambient + (1 - ambient) * np.abs(n @ np.array([0.3, -0.4, 0.86]))


def fit_axes(ax, points: np.ndarray) -> None:
    """Equal scales on a 3D axes, fitted around ``points``."""
    lo, hi = points.min(0), points.max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r); ax.set_ylim(c[1] - r, c[1] + r); ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))


# Shading of coloured renders: enough to read the shape, little enough to read the colour bar.
FIELD_AMBIENT = 0.7


def render_png(path: Path, points: np.ndarray, triangles: np.ndarray, title: str,
               face_color: np.ndarray | None = None, color_range=None, view=(25.0, -60.0),
               label: str = "", overlays=(), bounds: np.ndarray | None = None, metadata=None):
    """A shaded 3D view of a surface, optionally coloured by a per-triangle field on the fixed
    ``color_range`` (default: the field's min … max), in axes fitted around ``bounds`` (points
    of every frame of a run, so all its renders share the axes; default ``points``)."""
    plt = pyplot()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(6.4, 5.2), dpi=110)
    ax = fig.add_subplot(111, projection="3d")
    tri = points[triangles]
    if face_color is None:
        fc = plt.cm.bone(0.25 + 0.6 * lambert(tri, ambient=0.35))
    else:
        val = np.asarray(face_color, float)
        lo, hi = color_range if color_range is not None else (np.nanmin(val), np.nanmax(val))
        norm = plt.Normalize(lo, hi if hi > lo else lo + 1e-300)
        fc = plt.cm.viridis(norm(val))
        fc[:, :3] *= lambert(tri, ambient=FIELD_AMBIENT)[:, None]
        fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap="viridis"), ax=ax, shrink=0.6, label=label)
    ax.add_collection3d(Poly3DCollection(tri, facecolors=fc, edgecolors="none", linewidths=0))
    if overlays:
        ax.computed_zorder = False      # overlays (glyphs) over the surface, in the order drawn
    for draw in overlays:
        draw(ax)
    fit_axes(ax, points if bounds is None else bounds)
    ax.view_init(*view)
    ax.set_xlabel("x"); ax.set_ylabel("y"); ax.set_zlabel("z")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    from fem_skin.io.output import replace_atomically
    try:
        replace_atomically(Path(path), lambda tmp: fig.savefig(tmp, format="png", metadata=metadata))
    finally:
        plt.close(fig)
