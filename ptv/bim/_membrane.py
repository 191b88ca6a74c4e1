"""Membrane mechanics of elastic cells: Skalak (or neo-Hookean) shear and area
elasticity and Helfrich bending on a closed triangulated surface, forces per node.

Pure numerics (arrays in, arrays out).  Units: um, pN, pN um (energies); moduli in
uN/m are numerically pN/um (1 uN/m = 1e-6 N/m = 1 pN/um); a bending modulus in J is
converted to pN um (1 pN um = 1e-18 J).

Shear and area (Skalak et al. 1973, Biophys. J. 13, 245; the form of Barthes-Biesel,
Diaz & Dhenin 2002, J. Fluid Mech. 460, 211)
------------------------------------------------------------------------------
Each flat triangle is mapped linearly from its stress-free reference (the cell's rest
shape) to its current position; with F the 3 x 2 deformation gradient in a local
orthonormal frame of the reference triangle, C = F^T F has eigenvalues lambda_1^2,
lambda_2^2 (the principal stretches).  With I1 = lambda_1^2 + lambda_2^2 - 2 and
I2 = lambda_1^2 lambda_2^2 - 1 the strain energy per reference area is

    Skalak:       W = G_s / 4 (I1^2 + 2 I1 - 2 I2 + C I2^2),
    neo-Hookean:  W = G_s / 2 (I1 - 1 + 1 / (I2 + 1)),

G_s the shear modulus and, for Skalak, C = (K_a / G_s - 1) / 2 set by the area
dilatation modulus K_a = G_s (1 + 2 C) (small-deformation limit).  The principal
Cauchy tensions (force per current length) T_1 = (1 / lambda_2) dW / d lambda_1 are

    Skalak:  T_1 = G_s lambda_1 / lambda_2 [lambda_1^2 - 1 + C lambda_2^2 (lambda_1^2 lambda_2^2 - 1)]

(derivation: dI1/dl1 = 2 l1, dI2/dl1 = 2 l1 l2^2), so that plane strain (lambda_2 = 1)
gives T_1 = G_s lambda (lambda^2 - 1)(1 + C), T_2 = G_s C lambda (lambda^2 - 1), and
equibiaxial stretch T = G_s (lambda^2 - 1)(1 + C lambda^2 (lambda^2 + 1)); for
neo-Hookean T_1 = G_s / (lambda_1 lambda_2) (lambda_1^2 - 1 / (lambda_1 lambda_2)^2).
The nodal forces are -dE/dx of E = sum A_0 W, exactly: dE/dF = A_0 (dW/dI1 2 F +
dW/dI2 2 det(C) F C^-1), contracted with the reference shape-function gradients.  This
is the linear finite-element discretisation of Charrier, Shrivastava & Wu (1989),
used by most capsule and RBC codes.

Bending (Helfrich 1973): which discretisation and why
-----------------------------------------------------
Energy E_b = kappa / 2 int (2 H - c_0)^2 dA (H the mean curvature, 1/R on a sphere,
c_0 the spontaneous curvature).  Guckenberger, Schraml, Chen, Leonetti & Gekle (2016,
Comput. Phys. Commun. 207, 1) compare six bending algorithms for flat triangles: force
formulas from the Laplace-Beltrami operator (Meyer et al. 2003; their method E and
variants) and derivatives of discrete energies (Gompper & Kroll 1996; Juelicher 1996).
We use **Juelicher's discrete energy differentiated exactly** (an energy method):

    E_b = 2 kappa sum_i (M_i - c_0 A_i / 2)^2 / A_i,   M_i = 1/4 sum_{edges e at i} l_e theta_e,

l_e the edge length, theta_e the signed angle between the normals of the two
triangles sharing e (positive where the surface is convex), A_i the Voronoi area of
vertex i (the cotangent formula of Meyer et al. 2003, their Eq. 7); M_i / A_i is the
discrete mean curvature at i.  Why:

* the forces are the exact gradient of one energy, so they sum to zero and exert no
  torque (momentum and angular momentum are conserved to round-off), the dynamics in
  Stokes flow is dissipative (the discrete energy can only fall), and the forces can
  be checked against finite differences of the energy to round-off (tests);
* the formula needs no second-order curvature derivative (the Laplace-Beltrami force
  2 kappa [2 H (H^2 - K) + Delta H] of method E needs Delta H, i.e. fourth
  derivatives of the positions, which amplifies mesh noise and tightens the explicit
  time-step limit);
* with the Voronoi area the mean curvature converges like h^2 on the meshes used here.
  Measured on a sphere of radius 2 um (geodesic meshes, h = 0.8 / 0.4 / 0.2 / 0.1 um):
  largest error of M_i / A_i 2.4 / 0.66 / 0.17 / 0.04 %, energy 8 pi kappa to 1.1 /
  0.28 / 0.07 / 0.02 %; with Juelicher's original barycentric area (A_t / 3) the 12
  five-valent vertices stay 15 % off at every h and their force density grows like
  1/h^2.  The bending force on the sphere at c_0 = 0 (zero in the continuum), as a
  force density in units of kappa / R^3: largest 0.36 / 0.28 / 0.18 / 0.12, median
  0.035 / 0.040 / 0.017 / 0.004 (tests).

Its known weakness (Guckenberger et al. 2016): energy-derived forces converge slowly
pointwise (above: the largest sphere residual falls only like h^0.5, at the
five-valent vertices); the meshes of ptv.bim are subdivided icosahedra mapped
smoothly, nearly regular, and the membrane keeps its connectivity.  The Voronoi area
assumes non-obtuse triangles (true of these meshes; a mesh with obtuse triangles gets
a smaller, still positive, area and a less accurate curvature).
"""

import numpy as np

from ptv.errors import InputError

__all__ = ["Membrane", "MembraneMechanics", "topology", "J_PER_PN_UM"]

#: 1 pN um in J.
J_PER_PN_UM = 1e-18


class Membrane:
    """Elastic constants of a cell membrane (a healthy red cell by default).

    Parameters
    ----------
    shear_modulus_uN_m : float
        G_s (uN/m).  Default 5, inside the published 2-10 uN/m (which differ mainly
        by the constitutive law; with the Skalak law 2.4-2.75 uN/m fits
        ektacytometry and optical tweezers: pmc.ncbi.nlm.nih.gov/articles/PMC3605755);
        a boundary-integral RBC code uses 5.3 uN/m
        (github.com/aligurbu/SpectralBoundaryIntegralMethod.m).  docs/bim.md.
    area_modulus_uN_m : float
        Area dilatation modulus K_a = G_s (1 + 2 C) (uN/m).  Default 100 G_s = 500
        (Skalak C = 49.5).  The real bilayer is nearly inextensible (K_a ~ 3e5 uN/m,
        Evans & Waugh 1977); simulations use K_a / G_s ~ 50-200 (the code above:
        50) so that the area changes by under 1 %; 500 G_s keeps a red cell's below
        0.5 % up to 8.6 mm/s in the 12 x 10 um duct (docs/bim.md).  The explicit
        step's limit scales as 1/K_a, the semi-implicit step's (the default of
        :func:`ptv.bim.settle`) only through a looser bound (``AREA_DT`` in
        :mod:`ptv.bim._implicit`: 175 us for a red cell at 500 G_s).
    bending_modulus_J : float
        Helfrich kappa (J).  Default 3e-19 (the code above uses 2e-19 J; measured
        values ~1.8-4e-19 J).
    viscosity_ratio : float
        Inner / outer viscosity lambda, default 1 (a single layer).  Other values add
        the double layer of the velocity jump (:mod:`ptv.bim._double_layer`); the
        physiological value is ~5 (Wells & Schmid-Schoenbein 1969: 6 mPa s
        haemoglobin vs 1.2 mPa s plasma).
    spontaneous_curvature_1_um : float
        c_0 of the Helfrich energy (1/um), default 0.
    law : {"skalak", "neo-hookean"}
        The shear law; neo-Hookean ignores ``area_modulus_uN_m`` (its K_a is 3 G_s).
    area_law : {"triangle", "vertex"}
        Where Skalak's area term C I2^2 is evaluated.  "triangle" (default): on every
        flat triangle, as the rest of the law.  "vertex": on the ring of triangles
        around every vertex (the dilatation J_i = ring area / its stress-free area;
        the shear part, Skalak with C = 0, stays per triangle).  Both give the same
        energy for every uniform strain (the element tests).  Measured on a red cell
        settled at 2.83 mm/s (252 vertices; docs/bim.md, "The vertex area law does
        not remove the folds"), "vertex" does not remove the triangle-scale
        checkerboard of the area dilatation: the ~n patterns of triangle areas
        that keep every ring's area are held by G_s alone (n - 1 stiff modes
        instead of the triangle law's m = 2n - 4; tests/test_bim_membrane.py), the triangles' dilatation
        grows 8-16 x, and the cell narrows after ~18 ms where the triangle law's
        stays steady.  Kept as an option for such comparisons; ignored by the
        neo-Hookean law.
    """

    def __init__(self, shear_modulus_uN_m=5.0, area_modulus_uN_m=500.0, bending_modulus_J=3e-19,
                 viscosity_ratio=1.0, *, spontaneous_curvature_1_um=0.0, law="skalak", area_law="triangle"):
        self.shear_modulus_uN_m = _positive(shear_modulus_uN_m, "shear_modulus_uN_m")
        self.area_modulus_uN_m = _positive(area_modulus_uN_m, "area_modulus_uN_m")
        kb = float(bending_modulus_J)
        if not np.isfinite(kb) or kb < 0:
            raise InputError("bending_modulus_J must be zero or positive")
        self.bending_modulus_J = kb
        self.viscosity_ratio = _positive(viscosity_ratio, "viscosity_ratio")
        c0 = float(spontaneous_curvature_1_um)
        if not np.isfinite(c0):
            raise InputError("spontaneous_curvature_1_um must be finite")
        self.spontaneous_curvature_1_um = c0
        if law not in ("skalak", "neo-hookean"):
            raise InputError('law must be "skalak" or "neo-hookean"')
        self.law = law
        if law == "skalak" and self.area_modulus_uN_m <= 0.0:
            raise InputError("area_modulus_uN_m must be positive")
        if area_law not in ("triangle", "vertex"):
            raise InputError('area_law must be "triangle" or "vertex"')
        self.area_law = area_law

    @property
    def skalak_c(self):
        """Skalak's C = (K_a / G_s - 1) / 2."""
        return 0.5 * (self.area_modulus_uN_m / self.shear_modulus_uN_m - 1.0)

    @property
    def bending_modulus_pN_um(self):
        return self.bending_modulus_J / J_PER_PN_UM

    @property
    def stiffest_modulus_uN_m(self):
        """The largest in-plane modulus (sets the explicit time-step limit)."""
        return max(self.shear_modulus_uN_m, self.area_modulus_uN_m if self.law == "skalak"
                   else 3 * self.shear_modulus_uN_m)

    def __repr__(self):
        return (f"Membrane(shear_modulus_uN_m={self.shear_modulus_uN_m}, area_modulus_uN_m="
                f"{self.area_modulus_uN_m}, bending_modulus_J={self.bending_modulus_J}, "
                f"viscosity_ratio={self.viscosity_ratio}, law={self.law!r}"
                + ("" if self.area_law == "triangle" else f", area_law={self.area_law!r}") + ")")


def _positive(v, name):
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a positive number") from None
    if not np.isfinite(x) or x <= 0:
        raise InputError(f"{name} must be a positive number")
    return x


def _voronoi_areas(x, t):
    """Voronoi vertex areas (Meyer, Desbrun, Schroeder & Barr 2003, their Eq. 7):
    A_i = 1/8 sum over the edges ij of (cot alpha_ij + cot beta_ij) |x_i - x_j|^2.

    Returns the areas and, per triangle corner, the data of its cotangent term
    (i, j, l, cot, |u x v|, u . v) for the gradient."""
    A = np.zeros(len(x))
    corners = []
    for k in range(3):
        i, j, l = t[:, k], t[:, (k + 1) % 3], t[:, (k + 2) % 3]
        u = x[i] - x[l]
        v = x[j] - x[l]
        d = np.einsum("md,md->m", u, v)
        c = np.linalg.norm(np.cross(u, v), axis=1)
        cot = d / c
        e2 = np.einsum("md,md->m", x[j] - x[i], x[j] - x[i])
        np.add.at(A, i, cot * e2 / 8)
        np.add.at(A, j, cot * e2 / 8)
        corners.append((i, j, l, cot, c, d))
    return A, corners


def topology(triangles, n_vertices):
    """Edges of a closed, consistently oriented triangle mesh.

    Returns
    -------
    edges : (e, 4) int ndarray
        v0, v1 (the edge as traversed by its first triangle), a (the third vertex of
        that triangle), b (the third vertex of the other triangle).
    Raises InputError if the mesh is not closed (an edge with one triangle), not
    manifold, or not consistently oriented (an edge traversed twice the same way).
    """
    t = np.asarray(triangles, np.int64)
    d0 = t.ravel()
    d1 = np.roll(t, -1, axis=1).ravel()
    opp = np.roll(t, -2, axis=1).ravel()
    key = d0 * n_vertices + d1
    if len(np.unique(key)) != len(key):
        raise InputError("the membrane mesh is not consistently oriented (an edge is traversed twice "
                         "in the same direction) or not manifold")
    order = np.argsort(key)
    rkey = d1 * n_vertices + d0
    pos = np.searchsorted(key[order], rkey)
    pos = np.clip(pos, 0, len(key) - 1)
    twin = order[pos]
    if not np.all(key[twin] == rkey):
        raise InputError("the membrane mesh is not closed (an edge belongs to one triangle only)")
    first = np.nonzero(d0 < d1)[0]
    return np.stack([d0[first], d1[first], opp[first], opp[twin[first]]], axis=1)


class MembraneMechanics:
    """Energy and nodal forces of a membrane on a fixed triangulation.

    Parameters
    ----------
    reference_vertices : (n, 3) array
        Stress-free shape for shear and area (um).
    triangles : (m, 3) int array
        Outward-oriented, closed.
    shear_modulus, area_modulus : float
        G_s and K_a (pN/um = uN/m).
    bending_modulus : float
        kappa (pN um).
    spontaneous_curvature : float
        c_0 (1/um).
    law : {"skalak", "neo-hookean"}
    area_law : {"triangle", "vertex"}
        Skalak's area term per triangle or per vertex ring (:class:`Membrane`).
    closed : bool
        False for an open patch (element tests of the shear law): no bending, no
        topology or orientation check.
    """

    def __init__(self, reference_vertices, triangles, *, shear_modulus, area_modulus=None, bending_modulus=0.0,
                 spontaneous_curvature=0.0, law="skalak", area_law="triangle", closed=True):
        X = np.asarray(reference_vertices, float)
        t = np.asarray(triangles, np.int64)
        self.triangles = t
        self.n = len(X)
        if not closed and bending_modulus:
            raise InputError("bending needs a closed membrane")
        self.edges = topology(t, self.n) if closed else None
        self.G = float(shear_modulus)
        self.law = law
        self.C = 0.0 if law != "skalak" else 0.5 * (float(area_modulus) / self.G - 1.0)
        if area_law not in ("triangle", "vertex"):
            raise InputError('area_law must be "triangle" or "vertex"')
        self.area_law = area_law
        #: C of the per-triangle part (0 when the area term is on the vertex rings).
        self._C_tri = 0.0 if area_law == "vertex" else self.C
        self.kappa = float(bending_modulus)
        self.c0 = float(spontaneous_curvature)
        p = X[t]
        e1 = p[:, 1] - p[:, 0]
        e2 = p[:, 2] - p[:, 0]
        nrm = np.cross(e1, e2)
        self.A0 = 0.5 * np.linalg.norm(nrm, axis=1)
        if np.any(self.A0 <= 0):
            raise InputError("the membrane's reference mesh has degenerate triangles")
        a = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
        b = np.cross(nrm / (2 * self.A0[:, None]), a)
        D = np.empty((len(t), 2, 2))
        D[:, 0, 0] = np.einsum("md,md->m", e1, a)
        D[:, 0, 1] = np.einsum("md,md->m", e2, a)
        D[:, 1, 0] = np.einsum("md,md->m", e1, b)
        D[:, 1, 1] = np.einsum("md,md->m", e2, b)
        self.Dinv = np.linalg.inv(D)
        self.A0_ring = np.zeros(self.n)          # stress-free area of the triangles at each vertex
        for k in range(3):
            np.add.at(self.A0_ring, t[:, k], self.A0)
        vol = np.einsum("md,md->", p[:, 0], nrm) / 6.0
        if closed and vol <= 0:
            raise InputError("the membrane mesh must be oriented with outward normals (its volume is negative)")

    # -- shear and area -----------------------------------------------------------
    def _strain(self, x):
        return self._strain_p(x[self.triangles])

    def _strain_p(self, p):
        d = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=2)  # (m, 3, 2)
        F = d @ self.Dinv
        Cg = np.einsum("mki,mkj->mij", F, F)
        detC = Cg[:, 0, 0] * Cg[:, 1, 1] - Cg[:, 0, 1] * Cg[:, 1, 0]
        I1 = Cg[:, 0, 0] + Cg[:, 1, 1] - 2.0
        I2 = detC - 1.0
        return F, Cg, detC, I1, I2

    def _W(self, I1, I2, C=None):
        G = self.G
        C = self._C_tri if C is None else C
        if self.law == "skalak":
            W = G / 4 * (I1 ** 2 + 2 * I1 - 2 * I2 + C * I2 ** 2)
            dW1 = G / 2 * (I1 + 1)
            dW2 = G / 2 * (C * I2 - 1)
        else:
            W = G / 2 * (I1 - 1 + 1 / (I2 + 1))
            dW1 = np.full_like(I1, G / 2)
            dW2 = -G / 2 / (I2 + 1) ** 2
        return W, dW1, dW2

    def elastic_energy(self, x):
        """Shear + area energy (pN um) of vertices ``x`` (n, 3)."""
        x = np.asarray(x, float)
        _, _, detC, I1, I2 = self._strain(x)
        if np.any(detC <= 0):
            return np.inf
        E = float((self.A0 * self._W(I1, I2)[0]).sum())
        if self.area_law == "vertex" and self.C:
            J = self._ring_areas(x) / self.A0_ring
            E += float((self.C * self.G / 12.0 * self.A0_ring * (J ** 2 - 1.0) ** 2).sum())
        return E

    def _ring_areas(self, x):
        p = x[self.triangles]
        At = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        A = np.zeros(self.n)
        for k in range(3):
            np.add.at(A, self.triangles[:, k], At)
        return A

    def _vertex_area_gradients(self, x):
        """dE/dp (m, 3, 3) of the vertex-ring area energy sum_i C G / 12 A0_i (J_i^2 - 1)^2
        (A0_i the ring's stress-free area, J_i = A_i / A0_i): dE/dA_i = C G / 3 (J_i^2 - 1) J_i,
        and each triangle's area enters the rings of its three corners."""
        t = self.triangles
        J = self._ring_areas(x) / self.A0_ring
        s = (self.C * self.G / 3.0 * (J ** 2 - 1.0) * J)[t].sum(1)       # dE/dA_t
        p = x[t]
        N = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        n = N / np.linalg.norm(N, axis=1, keepdims=True)
        # dA_t/dx_k = n x (x_{k+2} - x_{k+1}) / 2 (in the plane, normal to the opposite edge)
        g = np.stack([0.5 * np.cross(n, p[:, (k + 2) % 3] - p[:, (k + 1) % 3]) for k in range(3)], axis=1)
        return s[:, None, None] * g

    def _triangle_gradients(self, p, C=None):
        """dE_t/dp (m, 3, 3) of each triangle's shear + area energy at corner
        positions p (m, 3, 3): [triangle, corner, coordinate] (``C``: Skalak's C of
        the per-triangle law, default the membrane's per-triangle part)."""
        F, Cg, detC, I1, I2 = self._strain_p(p)
        _, dW1, dW2 = self._W(I1, I2, C)
        Cinv = np.empty_like(Cg)
        Cinv[:, 0, 0] = Cg[:, 1, 1]; Cinv[:, 1, 1] = Cg[:, 0, 0]
        Cinv[:, 0, 1] = -Cg[:, 0, 1]; Cinv[:, 1, 0] = -Cg[:, 1, 0]
        Cinv /= detC[:, None, None]
        P = 2 * dW1[:, None, None] * F + (2 * dW2 * detC)[:, None, None] * (F @ Cinv)
        g = self.A0[:, None, None] * (P @ np.transpose(self.Dinv, (0, 2, 1)))  # dE/d(x1-x0), d(x2-x0)
        return np.stack([-(g[:, :, 0] + g[:, :, 1]), g[:, :, 0], g[:, :, 1]], axis=1)

    def elastic_forces(self, x):
        """-dE/dx of the shear + area energy (n, 3) pN."""
        x = np.asarray(x, float)
        g = self._triangle_gradients(x[self.triangles])
        if self.area_law == "vertex" and self.C:
            g = g + self._vertex_area_gradients(x)
        f = np.zeros_like(x)
        for k in range(3):
            np.add.at(f, self.triangles[:, k], -g[:, k])
        return f

    def elastic_hessian(self, x, step=1e-6, psd=False, sparse=False):
        """Hessian d^2E/dx^2 (3n, 3n) of the shear + area energy (pN/um), row and
        column 3 i + d for vertex i, coordinate d.

        Assembled from the 9 x 9 Hessians of the triangles, each from central
        differences of its exact gradient (all triangles at once: 18 gradient
        evaluations), with a step of ``step`` times the mean edge: relative error
        ~ step^2 from truncation plus ~1e-16 / step from round-off, ~1e-10 at the
        default (checked against differences of the forces in the tests).  Used as
        the Jacobian of the semi-implicit time step, where an error of 1e-6 would
        not matter either.  ``psd=True`` projects every triangle's 9 x 9 block onto
        the positive semi-definite cone (negative eigenvalues set to zero: the
        "projected Newton" Hessian of Teran, Sifakis, Irving & Fedkiw 2005): the
        exact Hessian of a membrane under compression is indefinite (its buckling
        modes), and a time-step Jacobian with such modes can be singular.
        ``sparse=True`` returns a scipy.sparse CSR matrix.  With ``area_law="vertex"``
        this is the Hessian of the per-triangle law (area term on the triangles): an
        approximation, stiffer than the exact one for the triangle-scale area modes
        the vertex law leaves to the shear modulus; the semi-implicit step needs only
        an approximate Jacobian (a W-method)."""
        x = np.asarray(x, float)
        t = self.triangles
        p = x[t]
        eps = step * float(np.linalg.norm(p[:, 1] - p[:, 0], axis=1).mean())
        Ht = np.empty((len(t), 9, 9))
        for c in range(9):
            k, d = divmod(c, 3)
            dp = np.zeros_like(p)
            dp[:, k, d] = eps
            Ht[:, :, c] = ((self._triangle_gradients(p + dp, self.C) - self._triangle_gradients(p - dp, self.C))
                           / (2 * eps)).reshape(len(t), 9)
        Ht = 0.5 * (Ht + np.transpose(Ht, (0, 2, 1)))
        if psd:
            w, v = np.linalg.eigh(Ht)
            Ht = np.einsum("mik,mk,mjk->mij", v, np.maximum(w, 0.0), v)
        idx = (3 * t[:, :, None] + np.arange(3)[None, None, :]).reshape(len(t), 9)
        if sparse:
            import scipy.sparse

            rows = np.broadcast_to(idx[:, :, None], Ht.shape).ravel()
            cols = np.broadcast_to(idx[:, None, :], Ht.shape).ravel()
            return scipy.sparse.coo_matrix((Ht.ravel(), (rows, cols)), shape=(3 * self.n, 3 * self.n)).tocsr()
        H = np.zeros((3 * self.n, 3 * self.n))
        np.add.at(H, (idx[:, :, None], idx[:, None, :]), Ht)
        return H

    # -- bending (Juelicher) -------------------------------------------------------
    def _bending_parts(self, x):
        t = self.triangles
        p = x[t]
        N = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        At = 0.5 * np.linalg.norm(N, axis=1)
        Ai, corners = _voronoi_areas(x, t)
        v0, v1, a, b = self.edges.T
        e = x[v1] - x[v0]
        le = np.linalg.norm(e, axis=1)
        N1 = np.cross(x[v1] - x[v0], x[a] - x[v0])  # triangle (v0, v1, a), outward
        N2 = np.cross(x[v0] - x[v1], x[b] - x[v1])  # triangle (v1, v0, b), outward
        theta = np.arctan2(np.einsum("ed,ed->e", np.cross(N1, N2), e) / le,
                           np.einsum("ed,ed->e", N1, N2))
        M = np.zeros(self.n)
        np.add.at(M, v0, 0.25 * le * theta)
        np.add.at(M, v1, 0.25 * le * theta)
        return p, N, At, Ai, e, le, N1, N2, theta, M, corners

    def mean_curvature(self, x):
        """Discrete mean curvature M_i / A_i (1/um) at every vertex (1/R on a sphere)."""
        parts = self._bending_parts(np.asarray(x, float))
        return parts[9] / parts[3]

    def bending_energy(self, x):
        """Helfrich energy (pN um), Juelicher's discretisation."""
        parts = self._bending_parts(np.asarray(x, float))
        Ai, M = parts[3], parts[9]
        if np.any(Ai <= 0):
            return np.inf
        return float((2 * self.kappa * (M - 0.5 * self.c0 * Ai) ** 2 / Ai).sum())

    def bending_forces(self, x):
        """-dE_b/dx (n, 3) pN."""
        x = np.asarray(x, float)
        if self.kappa == 0.0:
            return np.zeros_like(x)
        p, N, At, Ai, e, le, N1, N2, theta, M, corners = self._bending_parts(x)
        k, c0 = self.kappa, self.c0
        r = M - 0.5 * c0 * Ai
        dM = 4 * k * r / Ai                                    # dE/dM_i
        dA = -2 * k * (c0 * r / Ai + r ** 2 / Ai ** 2)         # dE/dA_i (M fixed)
        v0, v1, a, b = self.edges.T
        w = 0.25 * (dM[v0] + dM[v1])                           # dE/d(l theta)
        g = np.zeros_like(x)
        # d l / dx
        eh = e / le[:, None]
        gl = (w * theta)[:, None] * eh
        np.add.at(g, v1, gl)
        np.add.at(g, v0, -gl)
        # d theta / dx (Bridson, Marino & Fedkiw 2003; signs checked against finite
        # differences in the tests): with n1 = N1 / |N1|^2, n2 = N2 / |N2|^2,
        n1 = N1 / np.einsum("ed,ed->e", N1, N1)[:, None]
        n2 = N2 / np.einsum("ed,ed->e", N2, N2)[:, None]
        wl = (w * le)[:, None]
        ga = -le[:, None] * n1
        gb = -le[:, None] * n2
        s_a0 = np.einsum("ed,ed->e", x[a] - x[v0], eh)[:, None]
        s_a1 = np.einsum("ed,ed->e", x[a] - x[v1], eh)[:, None]
        s_b0 = np.einsum("ed,ed->e", x[b] - x[v0], eh)[:, None]
        s_b1 = np.einsum("ed,ed->e", x[b] - x[v1], eh)[:, None]
        g0 = (s_a1 * ga + s_b1 * gb) / le[:, None]
        g1 = -(s_a0 * ga + s_b0 * gb) / le[:, None]
        np.add.at(g, a, wl * ga)
        np.add.at(g, b, wl * gb)
        np.add.at(g, v0, wl * g0)
        np.add.at(g, v1, wl * g1)
        # d A_i / dx through the Voronoi areas: per corner l opposite edge (i, j),
        # A_i and A_j gain cot(angle at l) |x_j - x_i|^2 / 8.
        for i, j, l, cot, c, d in corners:
            u = x[i] - x[l]
            v = x[j] - x[l]
            uu = np.einsum("md,md->m", u, u)[:, None]
            vv = np.einsum("md,md->m", v, v)[:, None]
            c_ = c[:, None]; d_ = d[:, None]
            dcu = v / c_ - d_ * (vv * u - d_ * v) / c_ ** 3
            dcv = u / c_ - d_ * (uu * v - d_ * u) / c_ ** 3
            ev = x[j] - x[i]
            e2 = np.einsum("md,md->m", ev, ev)[:, None]
            wgt = (dA[i] + dA[j])[:, None] / 8.0
            np.add.at(g, i, wgt * (e2 * dcu - 2 * cot[:, None] * ev))
            np.add.at(g, j, wgt * (e2 * dcv + 2 * cot[:, None] * ev))
            np.add.at(g, l, -wgt * e2 * (dcu + dcv))
        return -g

    def energy(self, x):
        return self.elastic_energy(x) + (self.bending_energy(x) if self.kappa else 0.0)

    def forces(self, x):
        """Total nodal force (n, 3) pN the membrane exerts (= -dE/dx)."""
        f = self.elastic_forces(x)
        if self.kappa:
            f += self.bending_forces(x)
        return f
