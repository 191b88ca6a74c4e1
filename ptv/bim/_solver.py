"""Single-layer boundary-integral solver for rigid cells in Stokes flow.

Formulation
-----------
The velocity everywhere is the undisturbed flow plus single-layer potentials of every
surface (cells and the channel wall window):

    u(x) = u_inf(x) + (1 / 8 pi mu) sum_S int_S G(x, y) q(y) dS(y),
    G = I / r + r r^T / r^3,

where q is the force per area the surface exerts on the fluid (minus the traction the
fluid exerts on it).  Collocation at the element centres imposes, on a cell c,
u = U_c + Omega_c x (x - x_c) and, on the wall, u = 0 (the undisturbed flow already
vanishes there).  A force- and torque-free cell adds six unknowns (U_c, Omega_c) and
six equations (sum of a_j q_j = 0, sum of (y_j - x_c) x a_j q_j = 0).  The single layer
of a closed surface annihilates q = n; that one-dimensional null space per cell is
removed by adding n(x) s_c int q.n dS to the cell's rows (Pozrikidis 1992, 4.4), which
selects the solution with int q.n dS = 0 and leaves forces, torques and velocities
unchanged.

Units: lengths um, velocities mm/s, viscosity mPa s, forces pN (1 mPa s x 1 mm/s x
1 um = 1 pN), torques pN um, angular velocities rad/s (Omega x r with Omega in rad/s
and r in um is 1e-3 mm/s).
"""

import time
import warnings

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg
from scipy.spatial import cKDTree

from ptv.errors import InputError

from . import _kernels as K
from ._scene import Cell, ResolutionWarning, Scene, _vec3  # noqa: F401  (re-exported)
from ._solution import RAD_S, SELF_ORDER, Solution, VelocityTable, _inside, _Mesh, _plane_axes  # noqa: F401

__all__ = ["Cell", "Scene", "Solution", "VelocityTable", "solve", "ResolutionWarning"]

#: Largest dense system that may be solved by LU (unknowns); about 2 GB of float64.
MAX_DENSE = 16000
#: Above this many unknowns "auto" switches from dense LU to matrix-free GMRES.
MAX_LU = 12000
#: A gap smaller than this many local element sizes is under-resolved.
GAP_FACTOR = 0.5


def default_element_size(scene):
    """Element size (um) for about 1% in cell velocities and forces: a quarter of the
    smallest cell's volume-equivalent radius, at most 0.8 um (see docs/bim.md)."""
    if not scene.cells:
        return 0.8
    req = min((3 * abs(c.shape.volume()) / (4 * np.pi)) ** (1 / 3) for c in scene.cells)
    return float(np.clip(0.25 * req, 0.05, 0.8))


def solve(scene, element_size_um=None, *, wall_element_size_um=None, tol=2e-3, solver="auto",
          gmres_tol=1e-8):
    """Solve a scene: cell motions, forces, torques and the surface densities.

    Parameters
    ----------
    scene : Scene
    element_size_um : float, optional
        Mean edge length of the cell meshes (um); every cell is remeshed to it.  None:
        each cell keeps the mesh its shape was built with (the shape defaults, radius/4
        for spheres and 0.8 um for red cells, give about 1% in velocities and forces;
        see docs/bim.md), so cells of very different element sizes can be mixed.
    wall_element_size_um : float, optional
        Wall panel size next to the cells (um); default 1.5 x the cell element size.
        Panels coarsen away from the cells.
    tol : float
        Relative size of the disturbance left at the ends of the automatic wall window
        (sets the window length; see :class:`Channel`).
    solver : {"auto", "lu", "gmres"}
        Dense assembly and LU, or GMRES with matrix-free products (near field stored
        sparse, far field recomputed by one-point rules at every product).  "auto":
        LU up to ``MAX_LU`` unknowns.
    gmres_tol : float
        Relative residual at which GMRES stops.

    Returns
    -------
    Solution

    Warns
    -----
    ResolutionWarning
        When two surfaces (cell-cell or cell-wall) come closer than half the local
        element size: the density cannot resolve the gap and the forces there are
        unreliable.  Refine (smaller element size) to silence it.
    """
    t0 = time.perf_counter()
    if not isinstance(scene, Scene):
        raise InputError("solve needs a ptv.bim.Scene")
    mu = scene.viscosity_mpa_s
    if element_size_um is not None:
        h = float(element_size_um)
        if not np.isfinite(h) or h <= 0:
            raise InputError("element_size_um must be a positive number")
    shapes = []
    for c in scene.cells:
        s = c.shape
        if element_size_um is not None:
            s = s.remeshed(h)
        shapes.append(s.translated(c.position_um))
    if element_size_um is None:
        # Each cell keeps its own mesh (the shape defaults are sized for about 1%);
        # the wall follows the finest cell.
        h = min((s.element_size() for s in shapes), default=default_element_size(scene))
    ch = scene.channel
    wall = None
    window = None
    hw = None
    if ch is not None:
        for i, s in enumerate(shapes):
            if np.any(ch.wall_distance(s.vertices) <= 0):
                raise InputError(f"cell {i} does not fit inside the channel at its position")
        if shapes:
            allv = np.concatenate([s.vertices for s in shapes])
            x_lo, x_hi = allv[:, 0].min(), allv[:, 0].max()
        else:
            x_lo = x_hi = 0.0
        hw = 1.5 * h if wall_element_size_um is None else float(wall_element_size_um)
        if not np.isfinite(hw) or hw <= 0:
            raise InputError("wall_element_size_um must be a positive number")
        wall = ch.wall_nodes(x_lo, x_hi, hw, tol)
        window = (float(wall[:, :, 0].min()), float(wall[:, :, 0].max()))
    _check_overlaps(shapes)
    mesh = _Mesh(shapes, wall)
    gaps = _check_gaps(mesh, shapes, ch)
    t1 = time.perf_counter()

    N = len(mesh)
    free = [i for i, c in enumerate(scene.cells) if c.free]
    n_unk = 3 * N + 6 * len(free)
    if solver not in ("auto", "lu", "gmres"):
        raise InputError('solver must be "auto", "lu" or "gmres"')
    if n_unk > MAX_DENSE and solver == "lu":
        raise InputError(f"{n_unk} unknowns exceed the dense-solver limit {MAX_DENSE}")
    X = np.ascontiguousarray(mesh.cen)
    if not scene.cells:
        # An empty channel: the undisturbed flow already satisfies every boundary
        # condition, the density is exactly zero.
        info = {"unknowns": 0, "cell_elements": [], "wall_elements": len(mesh), "element_size_um": h,
                "wall_element_size_um": hw, "window_um": window, "min_gaps_um": gaps,
                "subdivision_limit_hits": 0, "time_mesh_s": t1 - t0, "time_assemble_s": 0.0,
                "time_solve_s": 0.0, "time_total_s": time.perf_counter() - t0}
        z = np.zeros((0, 3))
        return Solution(scene, mesh, np.zeros((N, 3)), z, z, z, z, info)
    owner = np.arange(N, dtype=np.int64)
    rhs = np.zeros(n_unk)
    rhs[:3 * N] = -scene.background(X).ravel()
    # Walls and end caps: the disturbance vanishes there (the undisturbed flow already
    # satisfies no-slip on the walls and is the inflow/outflow on the caps).
    rhs[3 * mesh.wall_slice.start:3 * mesh.wall_slice.stop] = 0.0
    # Low-rank deflation terms (rows, left vector, right vector) and the sparse
    # rigid-body coupling (COO entries) shared by the dense and iterative paths.
    deflation = []
    closed = list(mesh.cell_slices) + ([mesh.wall_slice] if ch is not None else [])
    for sl in closed:
        # Deflation of the single layer's null space q = n on every closed surface
        # (each cell, and the wall window closed by its end caps).
        idx = np.arange(sl.start, sl.stop)
        rows = (3 * idx[:, None] + np.arange(3)).ravel()
        area_c = mesh.area[sl].sum()
        s_c = 2 * np.sqrt(area_c / (4 * np.pi)) / (3 * mu) / area_c
        nint = mesh.nint[sl]
        if sl is mesh.wall_slice:  # wall densities are in the local frame (t1, t2, n)
            nint = np.zeros_like(nint)
            nint[:, 2] = mesh.area[sl]
        deflation.append((rows, s_c * mesh.nrm[sl].ravel(), nint.ravel()))
    ei, ej, ev = [], [], []

    def put(r0, c0, block):
        rr, cc = np.nonzero(np.ones_like(block, bool))
        ei.append(r0 + rr); ej.append(c0 + cc); ev.append(block[rr, cc])

    for c, sl in enumerate(mesh.cell_slices):
        idx = np.arange(sl.start, sl.stop)
        rows = (3 * idx[:, None] + np.arange(3)).ravel()
        area_c = mesh.area[sl].sum()
        s_c = 2 * np.sqrt(area_c / (4 * np.pi)) / (3 * mu) / area_c
        r = X[sl] - scene.cells[c].position_um
        cell = scene.cells[c]
        if cell.free:
            k = 3 * N + 6 * free.index(c)
            # Force and torque balance, scaled to be O(1) against velocity rows.
            scale = s_c * area_c / len(idx)
            mom = mesh.mom[sl] - mesh.area[sl, None] * cell.position_um
            for i, row in enumerate(idx):
                put(3 * row, k, -np.eye(3))
                put(3 * row, k + 3, _skew(r[i]))
                put(k, 3 * row, scale * mesh.area[row] * np.eye(3))
                put(k + 3, 3 * row, scale * _skew(mom[i]))
        else:
            W = cell.angular_velocity_rad_s / RAD_S
            rhs[rows] += (cell.velocity_mm_s + np.cross(W, r)).ravel()
    E = scipy.sparse.coo_matrix((np.concatenate(ev) if ev else np.zeros(0),
                                 (np.concatenate(ei) if ei else np.zeros(0, int),
                                  np.concatenate(ej) if ej else np.zeros(0, int))),
                                shape=(n_unk, n_unk)).tocsr()
    method = "lu" if (n_unk <= MAX_LU if solver == "auto" else solver == "lu") else "gmres"
    if method == "lu":
        A = np.zeros((n_unk, n_unk))
        hits = K.assemble(X, owner, *mesh.args(), A[:3 * N, :3 * N])
        t2 = time.perf_counter()
        A[:3 * N, :3 * N] /= 8 * np.pi * mu
        for rows, left, right in deflation:
            A[np.ix_(rows, rows)] += np.outer(left, right)
        Ec = E.tocoo()
        np.add.at(A, (Ec.row, Ec.col), Ec.data)
        sol = scipy.linalg.solve(A, rhs, overwrite_a=True, overwrite_b=False, check_finite=False)
        del A
        iterations = None
    else:
        sol, hits, iterations, t2 = _gmres(mesh, X, owner, N, n_unk, mu, deflation, E, rhs, gmres_tol)
    t3 = time.perf_counter()
    q = sol[:3 * N].reshape(N, 3)
    nc = len(scene.cells)
    U = np.zeros((nc, 3))
    W = np.zeros((nc, 3))
    F = np.zeros((nc, 3))
    T = np.zeros((nc, 3))
    for c, sl in enumerate(mesh.cell_slices):
        cell = scene.cells[c]
        if cell.free:
            k = 3 * N + 6 * free.index(c)
            U[c], W[c] = sol[k:k + 3], sol[k + 3:k + 6]
        else:
            U[c], W[c] = cell.velocity_mm_s, cell.angular_velocity_rad_s / RAD_S
        qa = q[sl] * mesh.area[sl, None]
        F[c] = -qa.sum(0)
        mom = mesh.mom[sl] - mesh.area[sl, None] * cell.position_um
        T[c] = -np.cross(mom, q[sl]).sum(0)
    info = {
        "unknowns": n_unk,
        "cell_elements": [s.triangles.shape[0] for s in shapes],
        "wall_elements": 0 if wall is None else len(wall),
        "element_size_um": h,
        "wall_element_size_um": hw,
        "window_um": window,
        "min_gaps_um": gaps,
        "subdivision_limit_hits": int(hits),
        "solver": method,
        "gmres_iterations": iterations,
        "time_mesh_s": t1 - t0,
        "time_assemble_s": t2 - t1,
        "time_solve_s": t3 - t2,
        "time_total_s": time.perf_counter() - t0,
    }
    return Solution(scene, mesh, q, U, W, F, T, info)


def _gmres(mesh, X, owner, N, n_unk, mu, deflation, E, rhs, tol):
    """Matrix-free GMRES: sparse near field + recomputed far field + low-rank terms."""
    args = mesh.args()
    kind, nodes, cen, size, area = args[:5]
    far = K.FAR
    counts = K.near_count(X, owner, kind, nodes, cen, size, far)
    indptr = np.concatenate([[0], np.cumsum(counts)])
    cols = np.empty(indptr[-1], np.int64)
    blocks = np.empty((indptr[-1], 3, 3))
    hits = K.near_fill(X, owner, *args, indptr, cols, blocks)
    near = scipy.sparse.bsr_matrix((blocks / (8 * np.pi * mu), cols, indptr), shape=(3 * N, 3 * N))
    t2 = time.perf_counter()
    c = 1.0 / (8 * np.pi * mu)
    buf = np.empty((N, 3))

    def matvec(x):
        x = np.asarray(x).ravel()
        q = np.ascontiguousarray(x[:3 * N].reshape(N, 3))
        y = E @ x
        y[:3 * N] += near @ q.ravel()
        K.apply_far(X, owner, kind, nodes, cen, size, area, far, q, buf)
        y[:3 * N] += c * buf.ravel()
        for rows, left, right in deflation:
            y[rows] += left * (right @ x[rows])
        return y

    # Jacobi-type preconditioner: inverse of each element's 3 x 3 self block (and 1
    # on the rigid-body unknowns, whose rows are already O(1)).
    diag = blocks[indptr[:-1] + np.array([np.nonzero(cols[indptr[i]:indptr[i + 1]] == i)[0][0]
                                           for i in range(N)])] / (8 * np.pi * mu)
    inv = np.linalg.inv(diag)

    def precond(x):
        x = np.asarray(x).ravel()
        y = x.copy()
        y[:3 * N] = np.einsum("nij,nj->ni", inv, x[:3 * N].reshape(N, 3)).ravel()
        return y

    A = scipy.sparse.linalg.LinearOperator((n_unk, n_unk), matvec=matvec, dtype=float)
    M = scipy.sparse.linalg.LinearOperator((n_unk, n_unk), matvec=precond, dtype=float)
    count = [0]

    def cb(_):
        count[0] += 1

    sol, info = scipy.sparse.linalg.gmres(A, rhs, M=M, rtol=tol, restart=200, maxiter=20,
                                          callback=cb, callback_type="pr_norm")
    if info != 0:
        warnings.warn(f"GMRES did not reach rtol={tol} in {count[0]} iterations; "
                      "results may be inaccurate", ResolutionWarning, stacklevel=3)
    return sol, hits, count[0], t2


def _skew(r):
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def _check_overlaps(shapes):
    for i, a in enumerate(shapes):
        for j, b in enumerate(shapes):
            if i != j and _inside(a.vertices, b.nodes6()).any():
                raise InputError(f"cells {i} and {j} overlap")


def _local_sizes(shape):
    """Points of a surface (vertices and element centres) and the local element size at
    each: the mean edge of the element, and at a vertex the largest of its elements."""
    p = shape.vertices[shape.triangles]
    h_tri = np.linalg.norm(p - np.roll(p, -1, axis=1), axis=-1).mean(1)
    h_vert = np.zeros(len(shape.vertices))
    np.maximum.at(h_vert, shape.triangles.ravel(), np.repeat(h_tri, 3))
    return np.concatenate([shape.vertices, p.mean(1)]), np.concatenate([h_vert, h_tri])


def _check_gaps(mesh, shapes, channel):
    """Minimal gaps between surfaces; warn where a gap is below GAP_FACTOR local
    element sizes (the larger of the two surfaces' element sizes there, so that a
    mesh graded towards a contact is judged by its fine elements)."""
    gaps = {}
    local = [_local_sizes(s) for s in shapes]
    trees = [cKDTree(p) for p, _ in local]
    for i in range(len(shapes)):
        pi, hi = local[i]
        for j in range(i + 1, len(shapes)):
            d, k = trees[j].query(pi)
            hloc = np.maximum(hi, local[j][1][k])
            gaps[f"cell{i}-cell{j}"] = float(d.min())
            w = int(np.argmin(d / hloc))
            if d[w] < GAP_FACTOR * hloc[w]:
                warnings.warn(f"cells {i} and {j} are {d[w]:.3g} um apart, less than half their element size "
                              f"{hloc[w]:.3g} um there; forces and velocities near the gap are unreliable: use "
                              f"elements <= {2 * d[w]:.3g} um near the gap", ResolutionWarning, stacklevel=3)
        if channel is not None:
            dw = channel.wall_distance(pi)
            gaps[f"cell{i}-wall"] = float(dw.min())
            ws = mesh.size[mesh.wall_slice]
            wc = mesh.cen[mesh.wall_slice]
            near = np.abs(wc[:, 0] - pi[:, 0].mean()) < 2 * np.ptp(pi[:, 0]) + 1
            hwall = float(ws[near].min() / np.sqrt(2)) if near.any() else float(ws.min())
            hloc = np.maximum(hi, hwall)
            w = int(np.argmin(dw / hloc))
            if dw[w] < GAP_FACTOR * hloc[w]:
                warnings.warn(f"cell {i} is {dw[w]:.3g} um from the wall, less than half the local element size "
                              f"{hloc[w]:.3g} um; results near the wall are unreliable: refine the cell and "
                              f"wall_element_size_um to <= {2 * dw[w]:.3g}", ResolutionWarning, stacklevel=3)
    return gaps
