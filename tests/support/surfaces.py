"""Developable test surfaces with exact intrinsic coordinates (skin-sliding reference §10.2): a flat
grid, a strip folded about x = 0, a polyhedral cylinder section; unfolding them gives the exact
end point of a walk."""
import numpy as np


def grid(nx, ny, x0=0.0, x1=1.0, y0=0.0, y1=1.0):
    """Regular grid, two triangles per cell split along the (i,j)-(i+1,j+1) diagonal; z = 0."""
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    U = np.array([[x, y] for y in ys for x in xs])
    F = []
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            b, c = a + 1, a + nx + 1
            F += [[a, b, c + 1], [a, c + 1, c]]
    return np.column_stack([U, np.zeros(len(U))]), np.array(F), U


def fold(x, y, bend):
    """Map unfolded (x, y) of the strip to 3D: leaf A (x <= 0) flat, leaf B rotated by `bend` about the y axis."""
    xb = np.maximum(x, 0.0)
    return np.column_stack([np.minimum(x, 0.0) + xb * np.cos(bend), y, xb * np.sin(bend)])


def locate_on_grid(U, F, p):
    """(face, bary) of 2D points p on a flat 2D triangulation U, by brute force."""
    faces, barys = [], []
    for q in np.atleast_2d(p):
        A = U[F]
        e1, e2, w = A[:, 1] - A[:, 0], A[:, 2] - A[:, 0], q - A[:, 0]
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        b1 = (w[:, 0] * e2[:, 1] - w[:, 1] * e2[:, 0]) / det
        b2 = (e1[:, 0] * w[:, 1] - e1[:, 1] * w[:, 0]) / det
        B = np.column_stack([1 - b1 - b2, b1, b2])
        f = int(np.argmax(B.min(axis=1)))
        faces.append(f)
        barys.append(B[f])
    return np.array(faces), np.array(barys)


def unfolded_coords(U, F, res):
    return np.einsum("ni,nij->nj", res.bary, U[F[res.face]])


def cylinder_section(radius, arc, n_arc, n_len, length=1.0):
    """Polyhedral cylinder: polygon vertices at angles theta_k in [0, arc], generators along y."""
    theta = np.linspace(0.0, arc, n_arc + 1)
    X2, F, U = grid(n_arc, n_len, 0.0, 1.0, 0.0, length)
    k = np.rint(U[:, 0] * n_arc).astype(int)
    X = np.column_stack([radius * np.sin(theta[k]), U[:, 1], radius * np.cos(theta[k])])
    chord = 2 * radius * np.sin(arc / n_arc / 2)
    Uu = np.column_stack([k * chord, U[:, 1]])  # unrolled polygon: exact intrinsic coordinates
    return X, F, Uu


def cone_fan(n=6, height=0.4, rings=2):
    """A non-developable vertex: an apex at (0, 0, height) ringed by n-gons of radius 1 .. rings at z = 0,
    counter-clockwise seen from above (normals up). Its angle defect makes a walk through the apex
    depend on the side it passes the apex on, and its symmetric fan gives exact ties between faces."""
    ang = 2 * np.pi * np.arange(n) / n
    X = [[0.0, 0.0, height]]
    for r in range(1, rings + 1):
        X += [[r * np.cos(a), r * np.sin(a), 0.0] for a in ang]
    ring = lambda r, k: 1 + (r - 1) * n + k % n  # noqa: E731
    F = [[0, ring(1, k), ring(1, k + 1)] for k in range(n)]
    for r in range(1, rings):
        for k in range(n):
            F += [[ring(r, k), ring(r + 1, k), ring(r + 1, k + 1)], [ring(r, k), ring(r + 1, k + 1), ring(r, k + 1)]]
    return np.array(X), np.array(F)
