"""Embedded backend: confined flow + heat transport on the structured grid.

Discretisation (cell-centred finite volumes, the MODFLOW 6 way; details and
the reasons in ``docs/aquifer.md``):

* **Flow**, per period, steady confined: ``sum_faces C (h_a - h_b) = Q_a``
  over the aquifer cells, constant heads in the outermost ring of cells
  (the boundary of :class:`aquifer.model.BoundarySpec`). Conductivity is
  fixed, so the matrix is factorised once (``splu``) and each period only
  solves for a new right-hand side; wells are source terms, so adding a well
  changes nothing but the right-hand side. Confining beds are impermeable.
* **Heat**, the ΔT = T - T_ambient field, implicit Euler, conservative:
  ``S/dt (θ' - θ) = - sum_faces [rho_w c_w F θ_upwind + G (θ_a - θ_b)] + sources``
  with S = c_aq V (thermal retardation), first-order upwind advection,
  G = face area x (lambda_bulk + rho_w c_w D_disp(q)) / distance (conduction
  plus the normal component of mechanical dispersion, cross terms dropped
  so that the matrix is an M-matrix: no over- or undershoot), injected water
  entering at its temperature, extracted water and water leaving through the
  constant-head ring leaving at the cell temperature, inflow through the
  ring entering at ambient temperature. Outer faces are insulated.
* A period of ``period_h`` is split into ``substeps`` equal steps. The
  transport matrix depends on the flow field only, so it is assembled (into
  a fixed sparsity pattern) and factorised or preconditioned once a period.

Model units inside: metre, day, joule, kelvin.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from aquifer import metrics as _metrics
from aquifer.attribution import AttributedWell, WindowedAttribution
from aquifer.model import (
    HOURS_PER_DAY,
    SECONDS_PER_DAY,
    TEMP_RANGE_C,
    AquiferSpec,
    Schedule,
    Well,
    validate_well,
)
from grid import physics
from grid.errors import AquiferError, ConfigError, require_finite, require_range
from grid.physics import PERIOD_H

__all__ = [
    "SteppingAquifer",
    "EmbeddedAquifer",
    "StepResult",
    "FlowSolver",
    "TransportOperator",
    "bicgstab_jacobi",
    "well_cells",
    "well_terms",
    "WellMetrics",
    "AquiferMetrics",
    "Geometry",
    "build_geometry",
    "DEFAULT_SUBSTEPS",
]

log = logging.getLogger(__name__)

#: Implicit steps per weekly period (see docs/aquifer.md, "time step").
DEFAULT_SUBSTEPS = 4
#: Deferred-correction passes of the TVD advection per substep.
DEFAULT_TVD_ITERATIONS = 1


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


def build_geometry(spec: AquiferSpec) -> Geometry:
    """Faces, conductances, storage and boundary cells of ``spec``'s grid."""
    g, p, c = spec.grid, spec.properties, spec.confining
    nlay, ny, nx, dx = g.nlay, g.ny, g.nx, g.cell_size_m
    dz = np.asarray(g.layer_thicknesses_m(), dtype=float)
    aq = np.zeros(nlay, dtype=bool)
    aq[list(g.aquifer_layers)] = True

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
    # second-upstream cells for the TVD correction: a - stride and b + stride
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
    face_b = np.concatenate([bx, by, bz])
    face_dir = np.concatenate([np.zeros_like(ax), np.ones_like(ay), np.full_like(az, 2)]).astype(np.int8)

    volume = (dx * dx * dz)[kk.ravel()]
    storage = c_lay[kk.ravel()] * volume

    ring = np.zeros((ny, nx), dtype=bool)
    ring[0, :] = ring[-1, :] = ring[:, 0] = ring[:, -1] = True
    flow_cell = np.broadcast_to(aq[:, None, None], idx.shape).ravel().copy()
    chd = (np.broadcast_to(ring, idx.shape).ravel()) & flow_cell

    xc = g.x_min_m + (np.arange(nx) + 0.5) * dx
    yc = g.y_min_m + (np.arange(ny) + 0.5) * dx
    b = spec.boundary
    a = math.radians(b.flow_direction_deg)
    xm, ym = 0.5 * (g.x_min_m + g.x_max_m), 0.5 * (g.y_min_m + g.y_max_m)
    head2d = b.head_m - b.regional_gradient * ((xc[None, :] - xm) * math.cos(a) + (yc[:, None] - ym) * math.sin(a))
    chd_head = np.broadcast_to(head2d, idx.shape).ravel().copy()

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


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    # numpy's pairwise sum, not BLAS ddot: a multi-threaded BLAS competing
    # with other processes for 2 cores made each 40k-element dot ~8 ms.
    return float(np.multiply(a, b).sum())


def bicgstab_jacobi(
    mat: sp.csr_matrix, inv_diag: np.ndarray, rhs: np.ndarray, x0: np.ndarray, rtol: float, maxiter: int = 500
) -> tuple[np.ndarray, int]:
    """Jacobi-preconditioned BiCGSTAB (van der Vorst 1992) from ``x0``.

    The transport matrix is an M-matrix dominated by its storage diagonal
    except next to pumping wells, so the diagonal preconditioner converges
    in 5-20 iterations; stops at ||r|| <= rtol ||rhs||. Returns (x, iterations).
    """
    x = x0.copy()
    r = rhs - mat @ x
    target = rtol * math.sqrt(_dot(rhs, rhs))
    if math.sqrt(_dot(r, r)) <= target:
        return x, 0
    r_hat = r.copy()
    rho = alpha = omega = 1.0
    v = np.zeros_like(x)
    p = np.zeros_like(x)
    for it in range(1, maxiter + 1):
        rho_new = _dot(r_hat, r)
        if rho_new == 0.0:
            break
        beta = (rho_new / rho) * (alpha / omega)
        rho = rho_new
        p = r + beta * (p - omega * v)
        p_hat = inv_diag * p
        v = mat @ p_hat
        alpha = rho / _dot(r_hat, v)
        s = r - alpha * v
        if math.sqrt(_dot(s, s)) <= target:
            x += alpha * p_hat
            return x, it
        s_hat = inv_diag * s
        t = mat @ s_hat
        tt = _dot(t, t)
        omega = _dot(t, s) / tt if tt > 0 else 0.0
        x += alpha * p_hat + omega * s_hat
        r = s - omega * t
        if math.sqrt(_dot(r, r)) <= target:
            return x, it
        if omega == 0.0:
            break
    raise AquiferError(f"heat transport solve did not reach rtol {rtol:g} in {it} BiCGSTAB iterations")


# ---------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class StepResult:
    """State after one period.

    ``period``: 0-based index of the period just simulated; ``time_h``: time at
    its end. ``well_temp_c``: temperature of each well's cell(s) at the end of
    the period (its extraction temperature) [°C]. ``energy_balance_error``:
    |storage change - (well energy in - boundary energy out)| over the gross
    energy turnover of the period (cell-wise storage gains and losses plus
    the well and boundary terms, as MODFLOW's percent discrepancy counts
    them; energies relative to ambient).
    ``storage_change_j``, ``well_energy_in_j`` (injection minus extraction),
    ``boundary_energy_out_j`` (leaving through the constant-head ring) [J].
    """

    period: int
    time_h: float
    period_h: float
    well_temp_c: Mapping[str, float]
    well_flow_m3_per_h: Mapping[str, float]
    energy_balance_error: float
    storage_change_j: float
    well_energy_in_j: float
    boundary_energy_out_j: float
    substeps: int
    solver_iterations: int
    wall_time_s: float


@dataclass(frozen=True)
class WellMetrics:
    """Per-well metrics so far (energies c_w V |T - T_amb| in GJ).

    ``stored_volume_m3``: volume held (injection adds, extraction removes,
    never below 0); ``thermal_radius_volume_m``: R_th of that volume;
    ``thermal_radius_field_m``: radius of the zone around the well with at
    least half its mean injection ΔT; ``stored_energy_gj``: injected minus
    extracted energy; ``recovery_efficiency``: over all storage cycles whose
    recovery has begun; ``..._by_year`` per complete year from the first
    injection, ``..._by_season`` per storage cycle (see :mod:`aquifer.metrics`).
    """

    well_id: str
    building_id: str
    kind: str
    temp_c: float
    stored_volume_m3: float
    thermal_radius_volume_m: float
    thermal_radius_field_m: float
    injected_energy_gj: float
    extracted_energy_gj: float
    stored_energy_gj: float
    recovery_efficiency: float
    recovery_efficiency_by_year: tuple[float, ...]
    recovery_efficiency_by_season: tuple[float, ...]


@dataclass(frozen=True)
class AquiferMetrics:
    """Metrics after ``period`` periods; ``subsurface_use_fraction``: share of
    aquifer cells with |ΔT| > 0.5 K; ``disturbed_volume_m3``: their volume [m³]."""

    period: int
    wells: Mapping[str, WellMetrics]
    subsurface_use_fraction: float
    disturbed_volume_m3: float = 0.0


@dataclass
class _WellState:
    well: Well
    cells: np.ndarray  # model cell indices
    weights: np.ndarray  # flow fraction per cell (sums to 1)
    history_flow_m3_per_h: list[float] = field(default_factory=list)
    history_temp_in_c: list[float] = field(default_factory=list)  # injection temp (nan when not injecting)
    history_temp_out_c: list[float] = field(default_factory=list)  # mean cell temperature over the period
    history_period_h: list[float] = field(default_factory=list)


def well_cells(spec: AquiferSpec, geom: Geometry, well: Well) -> tuple[np.ndarray, np.ndarray]:
    """Cells a well screens and its flow split over them (by transmissivity)."""
    g = spec.grid
    i, j = g.column_of(well.x_m, well.y_m)
    top, bottom = well.screen_m(g)
    tops = g.layer_tops_m()
    cells, weights = [], []
    for k in g.aquifer_layers:
        lt, lb = tops[k], tops[k] - geom.dz[k]
        overlap = min(lt, top) - max(lb, bottom)
        if overlap > 1e-9:
            cells.append(geom.index(k, i, j))
            weights.append(overlap * spec.properties.hydraulic_conductivity_m_per_d)
    w = np.asarray(weights, dtype=float)
    return np.asarray(cells, dtype=np.int64), w / w.sum()


def well_terms(
    n: int, placed: list[tuple[np.ndarray, np.ndarray]], q_m3_per_d: list[float]
) -> tuple[np.ndarray, np.ndarray]:
    """Cell flows of wells: (water into each cell, water leaving each cell through
    wells at the cell temperature) [m³/d], from each well's (cells, weights)
    and its flow (> 0 injection)."""
    q_cell = np.zeros(n)
    sink = np.zeros(n)
    for (cells, weights), q in zip(placed, q_m3_per_d):
        np.add.at(q_cell, cells, q * weights)
        if q < 0:
            np.add.at(sink, cells, -q * weights)
    return q_cell, sink


# ---------------------------------------------------------------------------
# The stepping model
# ---------------------------------------------------------------------------


class SteppingAquifer:
    """What every stepping backend shares: the wells and their histories, input
    checks, the field and well-temperature views and the metrics.

    A backend sets ``_spec``, ``geom`` (:class:`Geometry`), ``theta`` (ΔT of
    every cell, embedded order: row 0 = south) [K], ``head`` [m], ``_wells``,
    ``period``, ``time_h`` and ``_max_balance_error``, and implements ``step``.
    """

    _spec: AquiferSpec
    geom: Geometry
    theta: np.ndarray
    head: np.ndarray
    _wells: dict[str, _WellState]
    period: int
    time_h: float
    _max_balance_error: float
    #: implicit time steps per period
    substeps: int
    #: which model produced the results ("embedded", "mf6")
    backend: str = ""

    def step(
        self,
        flows_m3_per_h: Mapping[str, float],
        inj_temp_c: Mapping[str, float] | None = None,
        period_h: float = PERIOD_H,
    ) -> StepResult:
        """Advance one period with the applied flows (> 0 injection) [m³/h] (the backend's)."""
        raise NotImplementedError

    # -- wells ------------------------------------------------------------
    def _register(self, well: Well) -> None:
        validate_well(self._spec.grid, well)
        if well.well_id in self._wells:
            raise ConfigError("well.well_id", well.well_id, "an id not used by another well")
        cells, weights = well_cells(self._spec, self.geom, well)
        self._wells[well.well_id] = _WellState(well=well, cells=cells, weights=weights)

    def add_well(self, well: Well, group: str | None = None) -> None:
        """Add a well between periods (only the flow right-hand side changes).

        With source attribution on, ``group`` labels the well's injections
        (default: the shared group ``""``); a new label starts as a zero part
        of the field, so the parts still add up to it.
        """
        if not isinstance(well, Well):
            raise ConfigError("well", well, "a Well")
        self._register(well)
        self._attribute_well(well.well_id, group or "")
        self._spec = dataclasses.replace(self._spec, wells=self._spec.wells + (well,), schedule=None)
        log.info(
            "well %s (%s, %s) added at (%.1f, %.1f) m before period %d",
            well.well_id,
            well.building_id,
            well.kind,
            well.x_m,
            well.y_m,
            self.period,
        )

    def _attribute_well(self, well_id: str, label: str) -> None:
        """Source attribution of a new well's injections to group ``label`` (a backend
        without attribution ignores it)."""

    def attributed_model(self) -> EmbeddedAquifer | None:
        """The embedded model holding this model's field split by source (the state the
        field's forecast starts from, :mod:`aquifer.forecast`), or None without attribution."""
        return None

    @property
    def spec(self) -> AquiferSpec:
        """The description with every well added so far (no schedule)."""
        return self._spec

    @property
    def wells(self) -> tuple[Well, ...]:
        return tuple(s.well for s in self._wells.values())

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        return self._spec.grid.extent_m

    @property
    def max_energy_balance_error(self) -> float:
        return self._max_balance_error

    def _end_period(
        self,
        flows: Mapping[str, float],
        temps: Mapping[str, float],
        temp_sum: Mapping[str, float],
        period_h: float,
        d_storage: float,
        e_well: float,
        e_bound: float,
        gross: float,
        iterations: int,
        t0: float,
    ) -> StepResult:
        """Close a period both backends stepped the same way: the balance error (relative to
        the gross energy turnover, at least 1 J), each well's history (``temp_sum``: the sum of
        its cell temperatures over the substeps, as dT), the :class:`StepResult`, the clock."""
        amb = self._spec.properties.ambient_temp_c
        err = abs(d_storage - (e_well - e_bound)) / max(gross, 1.0)
        self._max_balance_error = max(self._max_balance_error, err)
        well_temp = {}
        for wid, ws in self._wells.items():
            q_h = flows.get(wid, 0.0)
            ws.history_flow_m3_per_h.append(q_h)
            ws.history_temp_in_c.append(temps.get(wid, math.nan) if q_h > 0 else math.nan)
            ws.history_temp_out_c.append(amb + temp_sum[wid] / self.substeps)
            ws.history_period_h.append(period_h)
            well_temp[wid] = amb + float(np.dot(ws.weights, self.theta[ws.cells]))
        result = StepResult(
            period=self.period,
            time_h=self.time_h + period_h,
            period_h=period_h,
            well_temp_c=well_temp,
            well_flow_m3_per_h={wid: flows.get(wid, 0.0) for wid in self._wells},
            energy_balance_error=err,
            storage_change_j=d_storage,
            well_energy_in_j=e_well,
            boundary_energy_out_j=e_bound,
            substeps=self.substeps,
            solver_iterations=iterations,
            wall_time_s=time.perf_counter() - t0,
        )
        self.period += 1
        self.time_h += period_h
        return result

    def _check_inputs(
        self, flows_m3_per_h: Mapping[str, float], inj_temp_c: Mapping[str, float] | None
    ) -> tuple[dict[str, float], dict[str, float]]:
        flows: dict[str, float] = {}
        known = ", ".join(self._wells) or "(no wells)"
        for wid, q in flows_m3_per_h.items():
            if wid not in self._wells:
                raise ConfigError("flows_m3_per_h", wid, f"a well id of the model ({known})")
            flows[wid] = require_finite(f"flows_m3_per_h[{wid}]", q)
        temps: dict[str, float] = {}
        for wid, t in (inj_temp_c or {}).items():
            if wid not in self._wells:
                raise ConfigError("inj_temp_c", wid, f"a well id of the model ({known})")
            temps[wid] = require_range(f"inj_temp_c[{wid}]", t, *TEMP_RANGE_C)
        for wid, q in flows.items():
            if q > 0 and wid not in temps:
                raise ConfigError(
                    f"inj_temp_c[{wid}]",
                    None,
                    f"an injection temperature in [{TEMP_RANGE_C[0]:g}, {TEMP_RANGE_C[1]:g}] °C for an injecting well",
                )
        return flows, temps

    def run(self, schedule: Schedule | None = None) -> list[StepResult]:
        """Run every period of ``schedule`` (default: the spec's)."""
        schedule = schedule or self._spec.schedule
        if schedule is None:
            raise ConfigError("schedule", None, "a Schedule (none given and none in the spec)")
        out = []
        for k in range(schedule.n_periods):
            flows, temps = schedule.period(k)
            out.append(self.step(flows, temps, schedule.period_h))
        return out

    # -- state ------------------------------------------------------------
    def temperature_c(self) -> np.ndarray:
        """Temperature of every cell, shape (nlay, ny, nx), row 0 = south [°C]."""
        g = self.geom
        return self._spec.properties.ambient_temp_c + self.theta.reshape(g.nlay, g.ny, g.nx)

    def delta_t_field_k(self) -> np.ndarray:
        """T - T_ambient averaged over the aquifer layers (thickness-weighted), (ny, nx) [K]."""
        g = self.geom
        th = self.theta.reshape(g.nlay, g.ny, g.nx)
        w = np.where(g.aquifer_layer, g.dz, 0.0)
        return np.tensordot(w / w.sum(), th, axes=(0, 0))

    def cell_centres_m(self) -> tuple[np.ndarray, np.ndarray]:
        """(x of each column (nx,), y of each row (ny,)) [m]."""
        gr = self._spec.grid
        d = gr.cell_size_m
        return gr.x_min_m + (np.arange(gr.nx) + 0.5) * d, gr.y_min_m + (np.arange(gr.ny) + 0.5) * d

    def heads_m(self) -> np.ndarray:
        g = self.geom
        return self.head.reshape(g.nlay, g.ny, g.nx)

    def well_temperatures_c(self) -> dict[str, float]:
        amb = self._spec.properties.ambient_temp_c
        return {wid: amb + float(np.dot(ws.weights, self.theta[ws.cells])) for wid, ws in self._wells.items()}

    def well_history(self, well_id: str) -> dict[str, np.ndarray]:
        """Per-period flow [m³/h], injection temp [°C] (nan when not injecting),
        mean extraction-cell temp [°C] and period length [h] of a well."""
        if well_id not in self._wells:
            raise ConfigError("well_id", well_id, f"one of {', '.join(self._wells) or '(no wells)'}")
        ws = self._wells[well_id]
        return {
            "flow_m3_per_h": np.asarray(ws.history_flow_m3_per_h),
            "temp_in_c": np.asarray(ws.history_temp_in_c),
            "temp_out_c": np.asarray(ws.history_temp_out_c),
            "period_h": np.asarray(ws.history_period_h),
        }

    def metrics(self, periods_per_year: int = 52) -> AquiferMetrics:
        """Per-well metrics so far and the subsurface-use fraction."""
        spec = self._spec
        p = spec.properties
        amb = p.ambient_temp_c
        field2d = self.delta_t_field_k()
        xs, ys = self.cell_centres_m()
        temps_now = self.well_temperatures_c()
        wells = list(self._wells.values())
        out: dict[str, WellMetrics] = {}
        thresholds = []
        for ws in wells:
            h = self.well_history(ws.well.well_id)
            vol = h["flow_m3_per_h"] * h["period_h"]
            v_in = np.where(vol > 0, vol, 0.0)
            t_in = np.where(vol > 0, h["temp_in_c"], amb)
            thresholds.append(0.5 * (float(np.sum(np.abs(t_in - amb) * v_in) / v_in.sum()) if v_in.sum() > 0 else 0.0))
        # every well's zone against the other wells of its kind, in one pass
        radii = _metrics.thermal_radii_from_field(
            field2d,
            xs,
            ys,
            [(ws.well.x_m, ws.well.y_m) for ws in wells],
            signs=[ws.well.sign for ws in wells],
            thresholds_k=thresholds,
        )
        for ws, r_field in zip(wells, radii):
            w = ws.well
            h = self.well_history(w.well_id)
            vol = h["flow_m3_per_h"] * h["period_h"]  # m³ per period, signed
            v_in = np.where(vol > 0, vol, 0.0)
            v_out = np.where(vol < 0, -vol, 0.0)
            t_in = np.where(vol > 0, h["temp_in_c"], amb)
            t_out = h["temp_out_c"]
            e_in = _metrics.thermal_energy_gj(v_in, t_in, amb, p.water_heat_capacity_j_per_m3_k)
            e_out = _metrics.thermal_energy_gj(v_out, t_out, amb, p.water_heat_capacity_j_per_m3_k)
            stored_v = _metrics.stored_volume_m3(vol)
            length = w.screen_length_m(spec.grid)
            r_vol = physics.thermal_radius_m(
                stored_v, length, p.aquifer_heat_capacity_j_per_m3_k, p.water_heat_capacity_j_per_m3_k
            )
            out[w.well_id] = WellMetrics(
                well_id=w.well_id,
                building_id=w.building_id,
                kind=w.kind,
                temp_c=temps_now[w.well_id],
                stored_volume_m3=stored_v,
                thermal_radius_volume_m=r_vol,
                thermal_radius_field_m=float(r_field),
                injected_energy_gj=float(e_in.sum()),
                extracted_energy_gj=float(e_out.sum()),
                stored_energy_gj=float(e_in.sum() - e_out.sum()),
                recovery_efficiency=_metrics.efficiency_so_far(t_out, v_out, t_in, v_in, amb),
                recovery_efficiency_by_year=_metrics.efficiency_by_year(
                    t_out, v_out, t_in, v_in, amb, periods_per_year
                ),
                recovery_efficiency_by_season=_metrics.efficiency_by_season(t_out, v_out, t_in, v_in, amb),
            )
        aq_theta = self.theta.reshape(self.geom.nlay, -1)[self.geom.aquifer_layer]
        aq_volume = self.geom.volume.reshape(self.geom.nlay, -1)[self.geom.aquifer_layer]
        frac = _metrics.subsurface_use_fraction(aq_theta)
        disturbed = _metrics.disturbed_volume_m3(aq_theta, aq_volume)
        return AquiferMetrics(
            period=self.period, wells=out, subsurface_use_fraction=frac, disturbed_volume_m3=disturbed
        )


class EmbeddedAquifer(SteppingAquifer):
    """The aquifer advanced period by period with applied well flows.

    ``solver``: "krylov" (default; Jacobi-preconditioned BiCGSTAB started
    from the previous temperatures) or "direct" (SuperLU factorisation once
    a period, reused by the substeps). ``substeps``: implicit steps per
    period; ``rtol``: relative residual of the Krylov solves.
    ``attribution``: source groups of the wells (:meth:`set_attribution`);
    ``attribution_reach_m``: carry each group's part only on a window of the
    grid within this distance (plus a margin) of the group's wells
    (:mod:`aquifer.attribution`); None: on the whole grid.
    """

    backend = "embedded"

    def __init__(
        self,
        spec: AquiferSpec,
        *,
        substeps: int = DEFAULT_SUBSTEPS,
        solver: str = "krylov",
        advection: str = "tvd",
        tvd_iterations: int = DEFAULT_TVD_ITERATIONS,
        rtol: float = 1e-10,
        attribution: Mapping[str, str] | None = None,
        attribution_reach_m: float | None = None,
    ) -> None:
        if not isinstance(spec, AquiferSpec):
            raise ConfigError("spec", spec, "an AquiferSpec")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ConfigError("substeps", substeps, "an integer >= 1")
        if solver not in ("direct", "krylov"):
            raise ConfigError("solver", solver, "one of direct, krylov")
        if advection not in ("upstream", "tvd"):
            raise ConfigError("advection", advection, "one of upstream, tvd")
        if isinstance(tvd_iterations, bool) or not isinstance(tvd_iterations, int) or tvd_iterations < 1:
            raise ConfigError("tvd_iterations", tvd_iterations, "an integer >= 1")
        self.advection = advection
        self.tvd_iterations = tvd_iterations
        self._spec = spec
        self.substeps = substeps
        self.solver = solver
        self.rtol = require_range("rtol", rtol, 0.0, 1e-3, low_open=True)
        t0 = time.perf_counter()
        self.geom = build_geometry(spec)
        self._flow = FlowSolver(self.geom)
        self._op = TransportOperator(self.geom)
        log.debug("built %d cells, flow factorised in %.3f s", self.geom.n, time.perf_counter() - t0)
        self.theta = np.zeros(self.geom.n)  # ΔT [K]
        self.head = np.where(self.geom.chd, self.geom.chd_head, 0.0)
        self._wells: dict[str, _WellState] = {}
        self.period = 0
        self.time_h = 0.0
        self._max_balance_error = 0.0
        for w in spec.wells:
            self._register(w)
        self._attr_groups: tuple[str, ...] = ()
        self._attr_of: dict[str, int] = {}
        self._attr: np.ndarray | None = None
        self._win: WindowedAttribution | None = None
        self.attribution_reach_m = (
            None
            if attribution_reach_m is None
            else require_range("attribution_reach_m", attribution_reach_m, 0.0, None, low_open=True)
        )
        self.max_attribution_error_k = 0.0
        if attribution is not None:
            self.set_attribution(attribution)

    # -- source attribution ---------------------------------------------------
    def set_attribution(self, groups: Mapping[str, str]) -> None:
        """Carry the ΔT field split by where the heat came from.

        ``groups[well_id]`` labels each well's injections (e.g. building and
        kind); wells without a label share the group ``""``. Transport is
        linear in ΔT for a given flow field, so each group's part is the same
        implicit transport of that group's injections alone (same matrix,
        its own right-hand side; the TVD limiter, which is not linear, is
        evaluated on the summed field and split over the parts, see
        :meth:`TransportOperator.tvd_source_split`), so the parts add up to
        the field (``max_attribution_error_k``: the largest gap at a well,
        solver tolerance). The parts start at zero: call this before the
        first step.

        With ``attribution_reach_m`` (the model's argument) each group's part
        is carried only on a window of the grid around the group's wells
        (:class:`aquifer.attribution.WindowedAttribution`): exactly zero at
        the wells beyond the reach, linear in the groups;
        ``max_attribution_error_k`` then also holds the heat of parts that
        left their windows (see docs/aquifer.md).
        """
        if self.period:
            raise ConfigError("attribution", "after stepping", "set before the first period")
        labels = sorted(set(groups.values()) | {""})
        self._attr_groups = tuple(labels)
        self._attr_of = {wid: labels.index(groups.get(wid, "")) for wid in self._wells}
        if self.attribution_reach_m is None:
            self._attr = np.zeros((len(labels), self.geom.n))
            return
        xs, ys = self.cell_centres_m()
        self._win = WindowedAttribution(
            self._op, xs, ys, self.attribution_reach_m, self._attr_groups, self._attributed_wells(), solver=self.solver
        )

    def _attributed_wells(self) -> dict[str, AttributedWell]:
        return {
            wid: AttributedWell(ws.well.x_m, ws.well.y_m, ws.cells, ws.weights, self._attr_of[wid])
            for wid, ws in self._wells.items()
        }

    def _attribute_well(self, well_id: str, label: str) -> None:
        if self._attr is None and self._win is None:
            return
        if label not in self._attr_groups:
            self._attr_groups = self._attr_groups + (label,)
            if self._attr is not None:
                self._attr = np.vstack([self._attr, np.zeros((1, self.geom.n))])
        self._attr_of[well_id] = self._attr_groups.index(label)
        if self._win is not None:
            self._win.update(self._attr_groups, self._attributed_wells())

    def attributed_model(self) -> EmbeddedAquifer | None:
        """Itself when it carries the attribution, else None."""
        return self if self._attr is not None or self._win is not None else None

    def attributed_delta_t_k(self, well_id: str) -> dict[str, float]:
        """ΔT at a well [K] by source group (empty without attribution; with windows, only the
        groups whose window holds the well: every other group's part is exactly 0 there)."""
        if self._win is not None:
            held, values = self._win.at_well(well_id)
            return {self._attr_groups[int(g)]: float(v) for g, v in zip(held, values)}
        if self._attr is None:
            return {}
        ws = self._wells[well_id]
        parts = self._attr[:, ws.cells] @ ws.weights
        return {g: float(v) for g, v in zip(self._attr_groups, parts)}

    def _step_attribution(
        self,
        mat: sp.csr_matrix,
        s_dt: np.ndarray,
        flow: np.ndarray,
        flows: Mapping[str, float],
        temps: Mapping[str, float],
        amb: float,
    ) -> None:
        if self._win is not None:
            self._win.step(
                self._op,
                mat,
                s_dt,
                flow,
                flows,
                temps,
                amb,
                self.substeps,
                self.tvd_iterations if self.advection == "tvd" else 0,
                rtol=self.rtol,
            )
            self._record_attribution_gap(self._win.total())
            return
        if self._attr is None:
            return
        geom = self.geom
        src = np.zeros_like(self._attr)
        for wid, q_h in flows.items():
            if q_h > 0:
                ws = self._wells[wid]
                g = self._attr_of.get(wid, self._attr_groups.index(""))
                np.add.at(src[g], ws.cells, geom.rho_c_w * q_h * HOURS_PER_DAY * ws.weights * (temps[wid] - amb))
        lu = spla.splu(mat.tocsc(), permc_spec="MMD_AT_PLUS_A")
        parts = self._attr
        for _ in range(self.substeps):
            rhs = s_dt[None, :] * parts + src
            new = lu.solve(rhs.T).T
            for _ in range(self.tvd_iterations if self.advection == "tvd" else 0):
                new = lu.solve((rhs + self._op.tvd_source_split(flow, new)).T).T
            parts = new
        self._attr = parts
        self._record_attribution_gap(parts.sum(axis=0))

    def _record_attribution_gap(self, total: np.ndarray) -> None:
        gap = total - self.theta
        err = max((abs(float(gap[ws.cells] @ ws.weights)) for ws in self._wells.values()), default=0.0)
        self.max_attribution_error_k = max(self.max_attribution_error_k, err)

    # -- stepping ---------------------------------------------------------
    def step(
        self,
        flows_m3_per_h: Mapping[str, float],
        inj_temp_c: Mapping[str, float] | None = None,
        period_h: float = PERIOD_H,
    ) -> StepResult:
        """Advance one period with the applied flows (> 0 injection) [m³/h].

        Wells missing from ``flows_m3_per_h`` are idle. Returns the period's
        :class:`StepResult`; extraction temperature = flow-weighted mean
        temperature of the well's cells at the end of the period.
        """
        t0 = time.perf_counter()
        flows, temps = self._check_inputs(flows_m3_per_h, inj_temp_c)
        period_h = require_range("period_h", period_h, 0.0, 8760.0, low_open=True)
        geom = self.geom
        amb = self._spec.properties.ambient_temp_c
        n = geom.n
        placed = [(self._wells[wid].cells, self._wells[wid].weights) for wid in flows]
        q_cell, sink = well_terms(n, placed, [q * HOURS_PER_DAY for q in flows.values()])
        src = np.zeros(n)  # J/d: rho c Q θ_inj of injecting cells
        for wid, q_h in flows.items():
            if q_h > 0:
                ws = self._wells[wid]
                np.add.at(src, ws.cells, geom.rho_c_w * q_h * HOURS_PER_DAY * ws.weights * (temps[wid] - amb))
        head, flow, q_chd = self._flow.solve(q_cell)
        self.head = head
        sink_all = sink + np.maximum(-q_chd, 0.0)
        dt_d = period_h / HOURS_PER_DAY / self.substeps
        mat, s_dt = self._op.matrix(dt_d, flow, sink_all)
        iterations = 0
        solve = self._make_solver(mat)
        theta = self.theta
        d_storage = 0.0
        e_well = 0.0
        e_bound = 0.0
        gross = 0.0
        temp_sum = {wid: 0.0 for wid in self._wells}
        for _ in range(self.substeps):
            rhs = s_dt * theta + src
            new, its = solve(rhs, theta)
            iterations += its
            for _ in range(self.tvd_iterations if self.advection == "tvd" else 0):
                new, its = solve(rhs + self._op.tvd_source(flow, new), new)
                iterations += its
            ds = float(_dot(geom.storage, new - theta))
            inj = float(src.sum()) * dt_d
            ext = float(_dot(geom.rho_c_w * sink, new)) * dt_d
            bnd = float(_dot(geom.rho_c_w * np.maximum(-q_chd, 0.0), new)) * dt_d
            d_storage += ds
            e_well += inj - ext
            e_bound += bnd
            # cell-wise storage turnover (MODFLOW-style 'storage in' + 'storage out'),
            # so a week without wells, where conduction only moves heat between
            # cells, is judged against the heat it moved, not against its ~0 net.
            gross += (
                float(_dot(geom.storage, np.abs(new - theta))) + float(np.abs(src).sum()) * dt_d + abs(ext) + abs(bnd)
            )
            theta = new
            for wid, ws in self._wells.items():
                temp_sum[wid] += float(np.dot(ws.weights, theta[ws.cells]))
        self.theta = theta
        if self._attr is not None or self._win is not None:
            self._step_attribution(mat, s_dt, flow, flows, temps, amb)
        result = self._end_period(flows, temps, temp_sum, period_h, d_storage, e_well, e_bound, gross, iterations, t0)
        log.debug(
            "period %d: balance error %.2e, %d iterations, %.1f ms",
            result.period,
            result.energy_balance_error,
            iterations,
            1e3 * result.wall_time_s,
        )
        return result

    def _make_solver(self, mat: sp.csr_matrix) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, int]]:
        if self.solver == "direct":
            lu = spla.splu(mat.tocsc(), permc_spec="MMD_AT_PLUS_A")
            return lambda rhs, x0: (lu.solve(rhs), 1)
        inv_diag = 1.0 / mat.diagonal()
        rtol = self.rtol
        return lambda rhs, x0: bicgstab_jacobi(mat, inv_diag, rhs, x0, rtol)
