"""The embedded backend's grid: geometry and static coefficients, the steady
confined flow solver and the heat transport operator (the discretisation is
described in :mod:`aquifer.embedded` and ``docs/aquifer.md``).

Below both :mod:`aquifer.embedded`, which steps them period by period, and
:mod:`aquifer.attribution`, which splits the transport by source.

Model units inside: metre, day, joule, kelvin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from aquifer.model import (
    SECONDS_PER_DAY,
    AquiferSpec,
)

__all__ = ["Geometry", "build_geometry", "FlowSolver", "dispersion_conductance", "TransportOperator"]


# ---------------------------------------------------------------------------
# Geometry and static coefficients
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Geometry:
    """Index arrays and static coefficients of a spec's grid (model units)."""

    nlay: int
    ny: int
    nx: int
    dx: float
    dz: np.ndarray  # (nlay,)
    aquifer_layer: np.ndarray  # (nlay,) bool
    face_a: np.ndarray  # (nf,) cell index of the first cell of each face
    face_b: np.ndarray  # (nf,) second cell (east, north or below of a)
    face_dir: np.ndarray  # (nf,) 0 = x, 1 = y, 2 = z
    face_area: np.ndarray  # (nf,) m²
    face_dist: np.ndarray  # (nf,) m, centre to centre
    face_a_up: np.ndarray  # (nf,) cell before a along the face direction (-1 at the edge)
    face_b_down: np.ndarray  # (nf,) cell after b along the face direction (-1 at the edge)
    cond_thermal: np.ndarray  # (nf,) J/(d K), conduction part of G
    flow_cond: np.ndarray  # (nf,) m²/d, hydraulic conductance (0 across confining beds)
    storage: np.ndarray  # (n,) J/K, c_aq V of each cell
    volume: np.ndarray  # (n,) m³
    chd: np.ndarray  # (n,) bool, constant-head cells
    chd_head: np.ndarray  # (n,) head at constant-head cells
    flow_cell: np.ndarray  # (n,) bool, aquifer cells (flow solved there)
    rho_c_w: float  # J/(m³ K)
    disp_long_m: float
    disp_trans_m: float

    @property
    def n(self) -> int:
        return self.nlay * self.ny * self.nx

    def index(self, k: int, i: int, j: int) -> int:
        return (k * self.ny + i) * self.nx + j


def _layer_properties(spec: AquiferSpec, aq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per layer (``aq``: the aquifer layers, else confining beds): the heat capacity [J/(m³ K)], the
    thermal conductivity [J/(d m K)] and the horizontal and vertical hydraulic conductivity [m/d]."""
    p, c = spec.properties, spec.confining
    rho_c_w = p.water_heat_capacity_j_per_m3_k
    c_aq_conf = c.porosity * rho_c_w + (1.0 - c.porosity) * c.solid_density_kg_per_m3 * c.solid_heat_capacity_j_per_kg_k
    lam_conf = (
        c.porosity * p.thermal_conductivity_water_w_per_m_k
        + (1.0 - c.porosity) * c.thermal_conductivity_solid_w_per_m_k
    )
    c_lay = np.where(aq, p.aquifer_heat_capacity_j_per_m3_k, c_aq_conf)
    lam_lay = np.where(aq, p.bulk_thermal_conductivity_w_per_m_k, lam_conf) * SECONDS_PER_DAY  # J/(d m K)
    kh_lay = np.where(aq, p.hydraulic_conductivity_m_per_d, 0.0)
    kv_lay = np.where(aq, p.vertical_conductivity_m_per_d, 0.0)
    return c_lay, lam_lay, kh_lay, kv_lay


def _second_upstream(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per face (x, y, z faces in order), the second-upstream cells for the TVD correction: a - stride
    and b + stride (-1 beyond the grid)."""
    nlay, ny, nx = idx.shape
    m1 = np.full((nlay, ny, nx), -1, dtype=np.int64)
    ax_up = m1.copy()
    ax_up[:, :, 1:] = idx[:, :, :-1]
    ay_up = m1.copy()
    ay_up[:, 1:, :] = idx[:, :-1, :]
    az_up = m1.copy()
    az_up[1:, :, :] = idx[:-1, :, :]
    bx_dn = m1.copy()
    bx_dn[:, :, :-1] = idx[:, :, 1:]
    by_dn = m1.copy()
    by_dn[:, :-1, :] = idx[:, 1:, :]
    bz_dn = m1.copy()
    bz_dn[:-1, :, :] = idx[1:, :, :]
    face_a_up = np.concatenate([ax_up[:, :, :-1].ravel(), ay_up[:, :-1, :].ravel(), az_up[:-1].ravel()])
    face_b_down = np.concatenate([bx_dn[:, :, 1:].ravel(), by_dn[:, 1:, :].ravel(), bz_dn[1:].ravel()])
    return face_a_up, face_b_down


def _boundary_heads(spec: AquiferSpec, shape: tuple[int, ...]) -> np.ndarray:
    """The head of every cell under the regional gradient (the constant heads of the boundary ring) [m]."""
    g = spec.grid
    nx, ny, dx = g.nx, g.ny, g.cell_size_m
    xc = g.x_min_m + (np.arange(nx) + 0.5) * dx
    yc = g.y_min_m + (np.arange(ny) + 0.5) * dx
    b = spec.boundary
    a = math.radians(b.flow_direction_deg)
    xm, ym = 0.5 * (g.x_min_m + g.x_max_m), 0.5 * (g.y_min_m + g.y_max_m)
    head2d = b.head_m - b.regional_gradient * ((xc[None, :] - xm) * math.cos(a) + (yc[:, None] - ym) * math.sin(a))
    chd_head = np.broadcast_to(head2d, shape).ravel().copy()
    return chd_head


def _flow_cells(aq: np.ndarray, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The cells that carry flow (the aquifer layers') and, of them, the constant-head boundary ring."""
    _, ny, nx = shape
    ring = np.zeros((ny, nx), dtype=bool)
    ring[0, :] = ring[-1, :] = ring[:, 0] = ring[:, -1] = True
    flow_cell = np.broadcast_to(aq[:, None, None], shape).ravel().copy()
    chd = (np.broadcast_to(ring, shape).ravel()) & flow_cell
    return flow_cell, chd


def build_geometry(spec: AquiferSpec) -> Geometry:
    """Faces, conductances, storage and boundary cells of ``spec``'s grid."""
    g, p = spec.grid, spec.properties
    nlay, ny, nx, dx = g.nlay, g.ny, g.nx, g.cell_size_m
    dz = np.asarray(g.layer_thicknesses_m(), dtype=float)
    aq = np.zeros(nlay, dtype=bool)
    aq[list(g.aquifer_layers)] = True

    rho_c_w = p.water_heat_capacity_j_per_m3_k
    c_lay, lam_lay, kh_lay, kv_lay = _layer_properties(spec, aq)

    idx = np.arange(nlay * ny * nx).reshape(nlay, ny, nx)
    kk = np.broadcast_to(np.arange(nlay)[:, None, None], idx.shape)

    # x faces
    ax, bx = idx[:, :, :-1].ravel(), idx[:, :, 1:].ravel()
    kx = kk[:, :, :-1].ravel()
    # y faces
    ay, by = idx[:, :-1, :].ravel(), idx[:, 1:, :].ravel()
    ky = kk[:, :-1, :].ravel()
    # z faces (b below a)
    az, bz = idx[:-1, :, :].ravel(), idx[1:, :, :].ravel()
    kz = kk[:-1, :, :].ravel()

    area_x = dx * dz[kx]
    area_y = dx * dz[ky]
    area_z = np.full(az.shape, dx * dx)
    dist_z = 0.5 * (dz[kz] + dz[kz + 1])

    cond_x = lam_lay[kx] * area_x / dx
    cond_y = lam_lay[ky] * area_y / dx
    # harmonic series of the two half cells
    cond_z = area_z / (
        0.5 * dz[kz] / np.maximum(lam_lay[kz], 1e-300) + 0.5 * dz[kz + 1] / np.maximum(lam_lay[kz + 1], 1e-300)
    )

    fc_x = kh_lay[kx] * area_x / dx
    fc_y = kh_lay[ky] * area_y / dx
    both = (kv_lay[kz] > 0) & (kv_lay[kz + 1] > 0)
    fc_z = np.zeros(az.shape)
    fc_z[both] = area_z[both] / (0.5 * dz[kz][both] / kv_lay[kz][both] + 0.5 * dz[kz + 1][both] / kv_lay[kz + 1][both])

    face_a = np.concatenate([ax, ay, az])
    face_a_up, face_b_down = _second_upstream(idx)
    face_b = np.concatenate([bx, by, bz])
    face_dir = np.concatenate([np.zeros_like(ax), np.ones_like(ay), np.full_like(az, 2)]).astype(np.int8)

    volume = (dx * dx * dz)[kk.ravel()]
    storage = c_lay[kk.ravel()] * volume

    flow_cell, chd = _flow_cells(aq, idx.shape)

    chd_head = _boundary_heads(spec, idx.shape)

    return Geometry(
        nlay=nlay,
        ny=ny,
        nx=nx,
        dx=dx,
        dz=dz,
        aquifer_layer=aq,
        face_a=face_a,
        face_b=face_b,
        face_dir=face_dir,
        face_area=np.concatenate([area_x, area_y, area_z]),
        face_dist=np.concatenate([np.full(ax.shape, dx), np.full(ay.shape, dx), dist_z]),
        face_a_up=face_a_up,
        face_b_down=face_b_down,
        cond_thermal=np.concatenate([cond_x, cond_y, cond_z]),
        flow_cond=np.concatenate([fc_x, fc_y, fc_z]),
        storage=storage,
        volume=volume,
        chd=chd,
        chd_head=chd_head,
        flow_cell=flow_cell,
        rho_c_w=rho_c_w,
        disp_long_m=p.dispersivity_long_m,
        disp_trans_m=p.dispersivity_trans_m,
    )


# ---------------------------------------------------------------------------
# Flow
# ---------------------------------------------------------------------------


class FlowSolver:
    """Steady confined flow with a once-factorised matrix.

    ``solve(q_cell)`` takes the well flow into every cell [m³/d] and returns
    (heads, face flows a->b [m³/d], constant-head inflow per cell [m³/d]).
    """

    def __init__(self, geom: Geometry) -> None:
        self.geom = geom
        unknown = geom.flow_cell & ~geom.chd
        self.unknown = unknown
        self.pos = np.full(geom.n, -1, dtype=np.int64)
        self.pos[unknown] = np.arange(int(unknown.sum()))
        active = geom.flow_cond > 0
        a, b, c = geom.face_a[active], geom.face_b[active], geom.flow_cond[active]
        self._faces = (a, b, c, active)
        m = int(unknown.sum())
        diag = np.zeros(m)
        ua, ub = unknown[a], unknown[b]
        np.add.at(diag, self.pos[a[ua]], c[ua])
        np.add.at(diag, self.pos[b[ub]], c[ub])
        both = ua & ub
        rows = np.concatenate([self.pos[a[both]], self.pos[b[both]], np.arange(m)])
        cols = np.concatenate([self.pos[b[both]], self.pos[a[both]], np.arange(m)])
        vals = np.concatenate([-c[both], -c[both], diag])
        mat = sp.csc_matrix((vals, (rows, cols)), shape=(m, m))
        self.lu = spla.splu(mat, permc_spec="MMD_AT_PLUS_A")
        # constant-head contribution to the right-hand side (fixed)
        rhs0 = np.zeros(m)
        h = geom.chd_head
        sel = ua & geom.chd[b]
        np.add.at(rhs0, self.pos[a[sel]], c[sel] * h[b[sel]])
        sel = ub & geom.chd[a]
        np.add.at(rhs0, self.pos[b[sel]], c[sel] * h[a[sel]])
        self.rhs0 = rhs0

    def solve(self, q_cell: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        geom = self.geom
        rhs = self.rhs0 + q_cell[self.unknown]
        head = np.where(geom.chd, geom.chd_head, 0.0)
        head[self.unknown] = self.lu.solve(rhs)
        a, b, c, active = self._faces
        flow = np.zeros(geom.face_a.shape)
        flow[active] = c * (head[a] - head[b])
        # water entering through constant-head cells = their net outflow to neighbours
        net_out = np.bincount(geom.face_a, weights=flow, minlength=geom.n) - np.bincount(
            geom.face_b, weights=flow, minlength=geom.n
        )
        q_chd = np.where(geom.chd, net_out - q_cell, 0.0)
        return head, flow, q_chd


# ---------------------------------------------------------------------------
# Transport
# ---------------------------------------------------------------------------


def dispersion_conductance(geom: Geometry, flow: np.ndarray) -> np.ndarray:
    """rho_w c_w D_nn A / d at every face [J/(d K)] from the face flows [m³/d].

    D_nn = (alpha_L q_n² + alpha_T q_t²) / |q| with q the Darcy flux vector
    at the face: normal part from the face flow, tangential part from the
    average of the two cells' centred fluxes.
    """
    if geom.disp_long_m == 0.0 and geom.disp_trans_m == 0.0:
        return np.zeros_like(flow)
    n = geom.n
    qn = flow / geom.face_area
    # cell-centred flux components: mean of the two faces in each direction
    qc = np.zeros((3, n))
    for d in range(3):
        sel = geom.face_dir == d
        w = 0.5 * qn[sel]
        qc[d] = np.bincount(geom.face_a[sel], weights=w, minlength=n) + np.bincount(
            geom.face_b[sel], weights=w, minlength=n
        )
    qt2 = np.zeros_like(qn)
    for d in range(3):
        comp = 0.5 * (qc[d][geom.face_a] + qc[d][geom.face_b])
        qt2 += np.where(geom.face_dir == d, 0.0, comp * comp)
    qabs = np.sqrt(qn * qn + qt2)
    with np.errstate(invalid="ignore", divide="ignore"):
        dnn = np.where(qabs > 0, (geom.disp_long_m * qn * qn + geom.disp_trans_m * qt2) / qabs, 0.0)
    conductance: np.ndarray = geom.rho_c_w * dnn * geom.face_area / geom.face_dist
    return conductance


class TransportOperator:
    """Fixed-pattern sparse assembly of the implicit heat-transport matrix."""

    def __init__(self, geom: Geometry) -> None:
        self.geom = geom
        n = geom.n
        a, b = geom.face_a, geom.face_b
        rows = np.concatenate([np.arange(n), a, b])
        cols = np.concatenate([np.arange(n), b, a])
        order = np.arange(rows.size, dtype=float) + 1.0
        pattern = sp.csr_matrix((order, (rows, cols)), shape=(n, n))
        self._perm = pattern.data.astype(np.int64) - 1
        self._indices = pattern.indices
        self._indptr = pattern.indptr

    def matrix(self, dt_d: float, flow: np.ndarray, sink_cell: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """A of ``A θ' = S/dt θ + sources`` and the diagonal S/dt.

        ``flow``: face flows a->b [m³/d]; ``sink_cell``: water leaving each cell
        at the cell temperature through wells and the constant-head ring [m³/d].
        """
        geom = self.geom
        rc = geom.rho_c_w
        g = geom.cond_thermal + dispersion_conductance(geom, flow)
        fpos = rc * np.maximum(flow, 0.0)  # a -> b, carried at θ_a
        fneg = rc * np.maximum(-flow, 0.0)  # b -> a, carried at θ_b
        s_dt = geom.storage / dt_d
        diag = s_dt + rc * sink_cell
        diag += np.bincount(geom.face_a, weights=fpos + g, minlength=geom.n)
        diag += np.bincount(geom.face_b, weights=fneg + g, minlength=geom.n)
        # row a, col b: -(inflow from b into a) - g ; row b, col a: -(inflow from a into b) - g
        vals = np.concatenate([diag, -fneg - g, -fpos - g])
        mat = sp.csr_matrix((vals[self._perm], self._indices, self._indptr), shape=(geom.n, geom.n))
        return mat, s_dt

    def tvd_source(self, flow: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Net TVD flux correction into each cell [J/d], evaluated at ``theta``.

        Face value = upwind value + van Leer limited slope (the scheme of
        MODFLOW 6 ADV "TVD", Harten-type limiter psi(r) = (r + |r|)/(1 + |r|));
        only the correction to first-order upwind is returned, to be added to
        the right-hand side (deferred correction). Internal fluxes only, so
        the correction conserves energy exactly.
        """
        geom = self.geom
        a, b = geom.face_a, geom.face_b
        _, _, num, den = self._tvd_differences(flow, theta)
        prod = num * den
        with np.errstate(invalid="ignore", divide="ignore"):
            slope = np.where(prod > 0, prod / (num + den), 0.0)
        # flux a->b correction: rho c F (theta_face - theta_up) = rho c F * slope
        corr = geom.rho_c_w * flow * slope
        return np.bincount(b, weights=corr, minlength=geom.n) - np.bincount(a, weights=corr, minlength=geom.n)

    def _tvd_differences(self, flow: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per face: upwind and downwind cells, and the limiter's differences (upwind − far upwind, down − up).

        A face without a far-upwind cell (at the boundary) takes the upwind
        value there, so its first difference is 0 and the face stays upwind.
        """
        geom = self.geom
        pos = flow > 0
        up = np.where(pos, geom.face_a, geom.face_b)
        down = np.where(pos, geom.face_b, geom.face_a)
        uu = np.where(pos, geom.face_a_up, geom.face_b_down)
        ok = uu >= 0
        th_uu = np.where(ok, theta[np.where(ok, uu, 0)], theta[up])
        return up, down, theta[up] - th_uu, theta[down] - theta[up]

    def tvd_source_split(self, flow: np.ndarray, parts: np.ndarray, total: np.ndarray | None = None) -> np.ndarray:
        """:meth:`tvd_source` of the field ``parts.sum(0)``, split over the parts (one row each).

        The limited slope of a face is ``kappa * (theta_down - theta_up)`` with
        ``kappa = num / (num + den)`` from the summed field; applying that
        kappa to each part's own difference gives corrections that add up to
        the field's exactly (the limiter's non-linearity is taken at the sum).
        ``total``: the field the limiter is taken at, when the rows are not
        parts that add up to it (sums of parts: the correction is linear in a row).
        """
        geom = self.geom
        a, b = geom.face_a, geom.face_b
        up, down, num, den = self._tvd_differences(flow, parts.sum(axis=0) if total is None else total)
        with np.errstate(invalid="ignore", divide="ignore"):
            kappa = np.where(num * den > 0, num / (num + den), 0.0)
        corr = geom.rho_c_w * flow * kappa * (parts[:, down] - parts[:, up])
        out = np.zeros_like(parts)
        for g in range(parts.shape[0]):
            out[g] = np.bincount(b, weights=corr[g], minlength=geom.n) - np.bincount(
                a, weights=corr[g], minlength=geom.n
            )
        return out
