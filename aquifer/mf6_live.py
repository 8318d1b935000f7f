"""Live MODFLOW 6 backend: a GWF + GWE simulation advanced one period at a time.

:class:`Mf6Aquifer` has the stepping API of :class:`aquifer.embedded.EmbeddedAquifer`
(it shares :class:`aquifer.embedded.SteppingAquifer`: wells, histories, input
checks, field views, metrics). It writes the simulation with
:func:`aquifer.flopy_backend.to_flopy` (every well listed at zero flow,
``periods`` weekly stress periods of ``substeps`` time steps each: TDIS needs
the number of periods up front) and drives ``libmf6`` through ``modflowapi``
(XMI): before each time step it writes the period's rates into the WEL
package's ``Q`` array and the injection temperatures into its TEMPERATURE
auxiliary (``AUXVAR`` and ``AUXVAR_IDM``; GWE SSM reads the latter in MODFLOW
6.7), after it reads the temperatures (GWE ``X``), heads (GWF ``X``) and the
constant-head flows (CHD ``SIMVALS``) back.

Wells added during the run (``add_well``): the simulation is **restarted at
the period boundary**: the running one is finalised, a new one with the new
well set and the remaining periods is written with the current temperatures
(and heads) as initial conditions. This is exact: the flow is steady in every
period (no head memory) and the temperature field is the whole transport
state. Pre-declared idle wells would need every well's cell up front, which a
run that places wells at run time does not know.

One live simulation per process: ``libmf6`` holds its model in global
memory. :meth:`Mf6Aquifer.close` finalises it (also done after the last
period and when the object is collected). Unit-response runs for the
interaction coefficients use the ``mf6`` executable instead, so they run
beside a live model.

Energy balance per period: the same definition as the embedded backend,
from MODFLOW 6's own state (storage change c_aq V ΔT of every cell against
the well energy and the energy leaving through the constant-head ring at the
cell temperature), relative to the gross turnover.

Source attribution (``attribution``, as the embedded backend's): MODFLOW 6's
field has no split by source, so a shadow embedded model on the same grid
carries the split and MODFLOW 6's field is re-split by it after every period
(:mod:`aquifer.shadow`): :meth:`Mf6Aquifer.attributed_delta_t_k` then gives
MODFLOW 6's ΔT at a well by source group, and :meth:`Mf6Aquifer.attributed_model`
the embedded model holding that split, from which the field's forecast starts
(:mod:`aquifer.forecast`).
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from aquifer.embedded import DEFAULT_SUBSTEPS, EmbeddedAquifer, SteppingAquifer, StepResult, build_geometry
from aquifer.model import HOURS_PER_DAY, AquiferSpec, Well
from aquifer.shadow import ShadowAttribution
from grid.errors import AquiferError, ConfigError, require_range
from grid.physics import PERIOD_H
from grid.runtime.mf6_locate import INSTALL_HINT, locate_mf6

__all__ = ["Mf6Aquifer"]

log = logging.getLogger("aquifer.mf6_live")

_LIVE_LOCK = threading.Lock()
_LIVE: list[Mf6Aquifer] = []  # the one instance whose simulation is initialised in libmf6


def _load_api() -> Any:
    try:
        from modflowapi import ModflowApi
    except ImportError as exc:  # pragma: no cover - a dependency of the project
        raise AquiferError(
            f"aquifer backend 'mf6' needs the Python package modflowapi ({exc}); pip install modflowapi"
        ) from None
    return ModflowApi


class Mf6Aquifer(SteppingAquifer):
    """MODFLOW 6 GWF + GWE stepped period by period (see module doc).

    ``periods``: stress periods of the simulation (the run's length);
    ``period_h``: length of each [h]; ``substeps``: MODFLOW time steps per
    period (as the embedded backend's implicit substeps). ``workspace``:
    folder for the MODFLOW files (default: a temporary folder, removed by
    :meth:`close`). ``exe`` / ``lib``: paths of ``mf6`` / ``libmf6`` (default:
    :func:`grid.runtime.mf6_locate.locate_mf6`). ``attribution``: source groups of
    the wells (as :meth:`aquifer.embedded.EmbeddedAquifer.set_attribution`), carried
    by a shadow embedded model (:class:`aquifer.shadow.ShadowAttribution`); None: none.
    """

    backend = "mf6"

    def __init__(
        self,
        spec: AquiferSpec,
        periods: int,
        *,
        period_h: float = PERIOD_H,
        substeps: int = DEFAULT_SUBSTEPS,
        workspace: str | Path | None = None,
        lib: str | None = None,
        attribution: Mapping[str, str] | None = None,
    ) -> None:
        if not isinstance(spec, AquiferSpec):
            raise ConfigError("spec", spec, "an AquiferSpec")
        if isinstance(periods, bool) or not isinstance(periods, int) or periods < 1:
            raise ConfigError(
                "periods", periods, "an integer >= 1 (MODFLOW 6 TDIS needs the number of periods up front)"
            )
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ConfigError("substeps", substeps, "an integer >= 1")
        self.period_h = require_range("period_h", period_h, 0.0, 8760.0, low_open=True)
        if lib is None:
            paths = locate_mf6()
            if paths.lib is None:
                raise AquiferError(f"aquifer backend 'mf6': {paths.lib_problem}; {INSTALL_HINT}")
            lib = paths.lib
        elif not Path(lib).is_file():
            raise AquiferError(f"aquifer backend 'mf6': the library {lib} does not exist; {INSTALL_HINT}")
        self._lib = str(lib)
        self._api_cls = _load_api()
        self.n_periods = periods
        self.substeps = substeps
        self._spec = spec
        self.geom = build_geometry(spec)
        self.theta = np.zeros(self.geom.n)
        self.head = np.where(self.geom.chd, self.geom.chd_head, spec.boundary.head_m)
        self._wells = {}
        self.period = 0
        self.time_h = 0.0
        self._max_balance_error = 0.0
        for w in spec.wells:
            self._register(w)
        self._shadow: ShadowAttribution | None = None
        if attribution is not None:
            self._shadow = ShadowAttribution(spec, attribution, substeps)
        self._own_ws = workspace is None
        self._root = Path(tempfile.mkdtemp(prefix="aquifer-mf6-")) if workspace is None else Path(workspace)
        self._root.mkdir(parents=True, exist_ok=True)
        #: the running simulation's modflowapi.ModflowApi (untyped library), None between segments
        self._api: Any = None
        self._segment = 0
        self.restarts = 0
        self.write_s = 0.0
        g = self.geom
        # embedded cell index -> MODFLOW node (0-based; MODFLOW rows run north to south)
        k, rest = np.divmod(np.arange(g.n), g.ny * g.nx)
        i, j = np.divmod(rest, g.nx)
        self._node_of = (k * g.ny + (g.ny - 1 - i)) * g.nx + j
        self._chd_cells = np.flatnonzero(g.chd)  # in to_flopy's CHD order
        log.info(
            "MODFLOW 6 backend: %d cells, %d periods of %g h, %d time steps each, lib %s",
            g.n,
            periods,
            self.period_h,
            substeps,
            self._lib,
        )

    # -- simulation lifecycle ---------------------------------------------------
    def _start(self) -> None:
        """Write and initialise the simulation of the remaining periods from the current state."""
        from aquifer.flopy_backend import to_flopy

        remaining = self.n_periods - self.period
        if remaining < 1:
            raise AquiferError(f"all {self.n_periods} periods of the MODFLOW 6 simulation are done (TDIS has no more)")
        with _LIVE_LOCK:
            if _LIVE and _LIVE[0] is not self:
                raise AquiferError(
                    "one live MODFLOW 6 simulation per process (libmf6 keeps its model in global memory); "
                    "close() the other Mf6Aquifer first"
                )
            _LIVE[:] = [self]
        t0 = time.perf_counter()
        ws = self._root / f"run{self._segment:02d}"
        if ws.exists():
            shutil.rmtree(ws)
        g = self.geom
        amb = self._spec.properties.ambient_temp_c
        to_flopy(
            self._spec,
            ws,
            schedule=None,
            n_periods=remaining,
            period_h=self.period_h,
            substeps=self.substeps,
            strt_temp_c=(amb + self.theta).reshape(g.nlay, g.ny, g.nx),
            strt_head_m=self.head.reshape(g.nlay, g.ny, g.nx) if self.period else None,
        )
        self.write_s += time.perf_counter() - t0
        api = self._api_cls(self._lib, working_directory=str(ws))
        try:
            api.initialize()
        except Exception as exc:  # anything libmf6 or modflowapi raise: an AquiferError naming the listing
            with _LIVE_LOCK:
                _LIVE.clear()
            raise AquiferError(
                f"MODFLOW 6 could not initialise the simulation in {ws}: {exc} (see {ws}/mfsim.lst)"
            ) from None
        self._api = api
        self._steps_done = 0
        self._segment += 1

        log.info(
            "MODFLOW 6 simulation %d started at period %d (%d periods left, %d wells) in %.2f s",
            self._segment,
            self.period,
            remaining,
            len(self._wells),
            time.perf_counter() - t0,
        )

    def _bind(self) -> None:
        """Pointers into libmf6 memory (after the first prepare_time_step: the period's lists are read then)."""
        api = self._api

        def ptr(name: str, comp: str, sub: str = "") -> Any:
            return api.get_value_ptr(api.get_var_address(name, comp, sub) if sub else api.get_var_address(name, comp))

        self._x_gwe = ptr("X", "GWE")
        self._x_gwf = ptr("X", "GWF")
        self._chd_q = ptr("SIMVALS", "GWF", "CHD")
        self._delt = ptr("DELT", "TDIS")
        self._entries: dict[str, np.ndarray] = {}
        if self._wells:
            self._wel_q = ptr("Q", "GWF", "WEL")
            self._wel_aux = [ptr("AUXVAR", "GWF", "WEL"), ptr("AUXVAR_IDM", "GWF", "WEL")]
            self._wel_nodes = ptr("NODELIST", "GWF", "WEL")
            for wid, ws_ in self._wells.items():
                n0 = sum(len(e) for e in self._entries.values())
                self._entries[wid] = np.arange(n0, n0 + len(ws_.cells))
        self._chd_nodes = ptr("NODELIST", "GWF", "CHD")

    def _layout_ok(self) -> bool:
        """Do libmf6's WEL and CHD node lists match the order to_flopy wrote (well by well, cell by cell)?"""
        expect = [self._node_of[ws.cells] for ws in self._wells.values()]
        if expect and not np.array_equal(np.asarray(self._wel_nodes) - 1, np.concatenate(expect)):
            return False
        return bool(np.array_equal(np.asarray(self._chd_nodes) - 1, self._node_of[self._chd_cells]))

    def close(self) -> None:
        """Finalise the simulation in libmf6 (idempotent); removes a temporary workspace."""
        self._finalize_segment()
        # a temporary workspace goes with the simulation, finished or not (nothing can resume from
        # it: its name is random), unless MODFLOW 6 failed and its listing file explains why
        if getattr(self, "_own_ws", False) and not getattr(self, "_keep_workspace", False):
            shutil.rmtree(self._root, ignore_errors=True)

    def _finalize_segment(self) -> None:
        """Finalise the running simulation in libmf6 (idempotent); the workspace stays."""
        api, self._api = getattr(self, "_api", None), None
        if api is not None:
            try:
                if self._steps_done:
                    api.finalize()
                # libmf6 6.7 aborts the process when finalising a simulation that never stepped;
                # _start is always followed by a step, so this only leaks after a failed first step
            except Exception as exc:  # pragma: no cover - reported, not raised, on the way out
                log.warning("MODFLOW 6 finalize: %s", exc)
            finally:
                with _LIVE_LOCK:
                    if _LIVE and _LIVE[0] is self:
                        _LIVE.clear()

    def __enter__(self) -> Mf6Aquifer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:  # a destructor must not raise
            pass

    @property
    def workspace(self) -> Path:
        return self._root

    # -- wells --------------------------------------------------------------------
    def add_well(self, well: Well, group: str | None = None) -> None:
        """Add a well between periods: the simulation restarts at this period boundary (module doc).
        With attribution, ``group`` labels the well's injections in the shadow (default ``""``)."""
        super().add_well(well, group)
        if self._shadow is not None:
            self._shadow.add_well(well, group)
        if self._api is not None:
            self._finalize_segment()
            self.restarts += 1
            log.info("MODFLOW 6 restarts at period %d with %d wells", self.period, len(self._wells))

    # -- stepping -----------------------------------------------------------------
    def _check_period(self, period_h: float) -> float:
        """``period_h`` checked: the simulation's period length, and a period left in TDIS."""
        period_h = require_range("period_h", period_h, 0.0, 8760.0, low_open=True)
        if abs(period_h - self.period_h) > 1e-9 * self.period_h:
            raise ConfigError(
                "period_h", period_h, f"{self.period_h:g} h, the period length of the MODFLOW 6 simulation (TDIS)"
            )
        if self.period >= self.n_periods:
            raise AquiferError(f"all {self.n_periods} periods of the MODFLOW 6 simulation are done (TDIS has no more)")
        return period_h

    def _well_entries(
        self, flows: Mapping[str, float], temps: Mapping[str, float]
    ) -> tuple[dict[str, np.ndarray], dict[str, float], float, np.ndarray]:
        """Per well its WEL entries' flows [m³/d] and inflow temperature [°C]; the heat injected
        [J/d above ambient] and the flow leaving through wells per cell [m³/d]."""
        geom = self.geom
        rc = geom.rho_c_w
        amb = self._spec.properties.ambient_temp_c
        q_entry: dict[str, np.ndarray] = {}
        t_entry: dict[str, float] = {}
        src_j_per_d = 0.0
        sink = np.zeros(geom.n)  # m³/d leaving through wells at the cell temperature
        for wid, ws in self._wells.items():
            q_d = flows.get(wid, 0.0) * HOURS_PER_DAY
            q_entry[wid] = q_d * ws.weights
            t_in = temps[wid] if q_d > 0 else amb
            t_entry[wid] = t_in
            if q_d > 0:
                src_j_per_d += rc * q_d * (t_in - amb)
            else:
                np.add.at(sink, ws.cells, -q_d * ws.weights)
        return q_entry, t_entry, src_j_per_d, sink

    def _time_step(self, q_entry: Mapping[str, np.ndarray], t_entry: Mapping[str, float]) -> None:
        """One MODFLOW 6 time step with these WEL flows and temperatures (its failure an AquiferError)."""
        api = self._api
        layout_ok = True
        try:
            api.prepare_time_step(0.0)
            if not self._steps_done:
                self._bind()
            for wid, e in self._entries.items():
                self._wel_q[e] = q_entry[wid]
                for aux in self._wel_aux:
                    aux[e, 0] = t_entry[wid]
            api.do_time_step()
            api.finalize_time_step()
            if not self._steps_done:
                layout_ok = self._layout_ok()
        except Exception as exc:  # anything libmf6, modflowapi or their arrays raise: an AquiferError
            self._keep_workspace = True  # the listing file is the diagnosis: close() leaves it
            raise AquiferError(
                f"MODFLOW 6 failed in period {self.period}: {exc} (see {self._root}/run{self._segment - 1:02d}/mfsim.lst)"
            ) from None
        self._steps_done += 1
        if not layout_ok:
            self._keep_workspace = True
            self.close()
            raise AquiferError(
                "MODFLOW 6 WEL / CHD entries are not in the order written (unexpected libmf6 memory layout)"
            )

    def step(
        self,
        flows_m3_per_h: Mapping[str, float],
        inj_temp_c: Mapping[str, float] | None = None,
        period_h: float = PERIOD_H,
    ) -> StepResult:
        """Advance one period with the applied flows (> 0 injection) [m³/h] (see EmbeddedAquifer.step)."""
        t0 = time.perf_counter()
        flows, temps = self._check_inputs(flows_m3_per_h, inj_temp_c)
        period_h = self._check_period(period_h)
        if self._api is None:
            self._start()
        geom = self.geom
        rc = geom.rho_c_w
        amb = self._spec.properties.ambient_temp_c
        q_entry, t_entry, src_j_per_d, sink = self._well_entries(flows, temps)
        theta = self.theta
        d_storage = e_well = e_bound = gross = 0.0
        temp_sum = {wid: 0.0 for wid in self._wells}
        for _ in range(self.substeps):
            self._time_step(q_entry, t_entry)
            dt_d = float(self._delt[0])
            new = np.asarray(self._x_gwe)[self._node_of] - amb
            out_chd = np.maximum(-np.asarray(self._chd_q, dtype=float), 0.0)  # m³/d leaving through the ring
            ds = float(np.multiply(geom.storage, new - theta).sum())
            inj = src_j_per_d * dt_d
            ext = float(np.multiply(rc * sink, new).sum()) * dt_d
            bnd = float(np.multiply(rc * out_chd, new[self._chd_cells]).sum()) * dt_d
            d_storage += ds
            e_well += inj - ext
            e_bound += bnd
            gross += float(np.multiply(geom.storage, np.abs(new - theta)).sum()) + abs(inj) + abs(ext) + abs(bnd)
            theta = new
            for wid, ws in self._wells.items():
                temp_sum[wid] += float(np.dot(ws.weights, theta[ws.cells]))
        self.theta = theta
        self.head = np.asarray(self._x_gwf, dtype=float)[self._node_of]
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(self.head))):
            raise AquiferError(f"MODFLOW 6 returned non-finite temperatures or heads in period {self.period}")
        result = self._end_period(flows, temps, temp_sum, period_h, d_storage, e_well, e_bound, gross, 0, t0)
        if self.period >= self.n_periods:
            self.close()
        if self._shadow is not None:
            self._shadow.step(flows, temps, period_h, theta)
        log.debug(
            "period %d: balance error %.2e, %.0f ms",
            result.period,
            result.energy_balance_error,
            1e3 * result.wall_time_s,
        )
        return result

    # -- source attribution (the shadow, aquifer.shadow) ------------------------------
    def attributed_model(self) -> EmbeddedAquifer | None:
        """The shadow embedded model holding MODFLOW 6's field split by source (None without attribution)."""
        return self._shadow.model if self._shadow is not None else None

    def attributed_delta_t_k(self, well_id: str) -> dict[str, float]:
        """MODFLOW 6's ΔT at a well [K] by source group (empty without attribution)."""
        if well_id not in self._wells:
            raise ConfigError("well_id", well_id, f"one of {', '.join(self._wells) or '(no wells)'}")
        return self._shadow.attributed_delta_t_k(well_id) if self._shadow is not None else {}

    @property
    def max_shadow_correction_k(self) -> float | None:
        """Largest |MODFLOW 6's ΔT − the shadow's| at a well after one period, before the re-split [K]."""
        return self._shadow.max_correction_k if self._shadow is not None else None

    @property
    def max_unattributed_k(self) -> float | None:
        """Largest ΔT at a well that no source group could take (the group ``""``) [K]."""
        return self._shadow.max_unattributed_k if self._shadow is not None else None
