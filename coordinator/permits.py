"""The coordinator as permit authority for new wells (paper Section 3 spacing policy).

A building asks for a doublet (``PermitRequest`` on ``permits/<id>/request``)
with the volume each well is designed to store. The authority answers on
``permits/<id>/reply``; a grant carries that volume as the yearly volume each
well may take (``design_volume_m3``, the volume of the wells' design R_th):

* it tries up to ``adoption.site_tries`` (K) random sites inside the
  building's plot, seeded by the scenario seed, the building and the request
  number (the same run gives the same sites): a warm well uniformly in the
  plot, its cold well at d R̄ to 1.5 d R̄ from it in a random direction, both
  inside the plot;
* it grants the first site where **every** well of the opposite temperature
  (the doublet's own other well included) is at least ``d * R̄`` away and
  every well of the same temperature of other doublets at least
  ``d_same * R̄`` away, R̄ being the mean of the two wells' design thermal
  radii (:func:`grid.physics.thermal_radius_m` of their design volumes),
  ``d = buildings.spacing_factor`` and ``d_same = buildings.same_kind_factor``
  (the policy lever of the paper's Fig. 5): the spacing rule of
  :mod:`grid.siting`, which the scenario's random placement uses too;
* a request that names its sites (``warm_xy_m`` / ``cold_xy_m``) is checked
  at those sites only (a site outside the aquifer is denied);
* a denial says why: no site out of K, bad volume, unknown building,
  duplicate request number, the building's doublet limit. Denials are
  counted by reason; nothing in a request can crash the authority.

Granted wells join the set the next requests are checked against, with the
period from which they pump (the grant's period plus the construction
delay). The scenario's pre-placed doublets are in the set from period 0.

With ``buildings.permit_rule = "predicted"`` (Rostampour et al., Applied
Energy 242, 2019: manage the interaction, not a distance) a site is judged by
the aquifer's forecast instead of the spacing circles:

* the K seeded sites are drawn as above; a site is screened out only when a
  well of it would sit closer than :data:`PREDICTED_MIN_SPACING_FACTOR` R̄ to
  another well (any kind; the doublet's own pair included);
* the screened sites are ranked by their clearance (the smallest distance to
  another building's opposite-kind well, in R̄; ties in draw order) and the
  first :data:`PREDICTED_MAX_CHECKS` are sent one by one to the aquifer as a
  ``PermitCheck`` (:meth:`PermitAuthority.begin` and :meth:`~PermitAuthority.resume`
  hand each check out as a :class:`PredictedCheck` and take its answer;
  :meth:`~PermitAuthority.decide` asks the ``check`` function: a query on
  ``aquifer/permit_check`` in the running system, a stub in tests), with every permitted well and its
  design volume, and each building's expected season volumes where its
  request gave them (``storage_volume_m3`` / ``recovery_volume_m3``: what each
  of its doublets moves for cooling and for heating in a year, from its own
  demand, clipped to the permit's yearly volume; the latest request of a
  building sets them for all its doublets, which share its flow; pre-placed
  doublets keep the symmetric design schedule);
* the first site at which no well is predicted above
  ``coordination.interaction_limit_k`` over :data:`PREDICTION_YEARS` years is
  granted. A well counts when it is one of the candidate's, or when the
  candidate raises its predicted maximum by more than
  :data:`PREDICTED_ADDED_TOL_K` (a well the candidate does not reach cannot
  be harmed by it). Otherwise the denial (category ``predicted``) names the
  harmed well of the site that came closest and its predicted disturbance,
  and :attr:`PermitAuthority.harmed` counts the wells denials named;
* no answer from the aquifer (or an answer with an error) is a denial
  (``unchecked``): never a grant without a prediction.

:func:`first_doublet_grants` asks, for a scenario as it stands, how many
buildings get a system at all: each building in a seeded order asks for its
first doublet, as an adopting building does, until it is granted one or has
been denied ``adoption.max_denials`` times (no processes, no aquifer: always
under the spacing rule, whatever ``permit_rule`` says).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from grid import physics
from grid.protocol import messages as m
from grid.protocol.scenario import BuildingSite, Scenario
from grid.siting import PAIR_SPREAD, PlacedWell, check_site, cold_wells_xy, inside

log = logging.getLogger("coordinator.permits")

#: Largest design volume a request may ask for [m³ per well and season].
MAX_DESIGN_VOLUME_M3 = 1e7

#: rule "predicted": no well of a new doublet closer than this to another well, of either kind [R̄]
PREDICTED_MIN_SPACING_FACTOR = 1.0
#: rule "predicted": at most this many sites of one request are checked by the aquifer
PREDICTED_MAX_CHECKS = 3
#: rule "predicted": a permitted well blocks a site only if the site raises its predicted maximum by more [K]
PREDICTED_ADDED_TOL_K = 0.01
#: rule "predicted": how far ahead the aquifer predicts [years]
PREDICTION_YEARS = 5
#: rule "predicted": periods per step of the aquifer's prediction (docs/city.md: the error this costs)
PREDICTION_PERIODS_PER_STEP = 4

#: sends a permit check to the aquifer and returns its reply, or None when none came
PermitCheckFn = Callable[[m.PermitCheck], "m.PermitCheckReply | None"]


def doublet_well_ids(building_id: str, doublet_no: int) -> tuple[str, str]:
    """(warm, cold) well ids of a building's n-th doublet (1-based): ``b01-warm``, ``b01-2-warm``, ..."""
    stem = building_id if doublet_no <= 1 else f"{building_id}-{doublet_no}"
    return f"{stem}-warm", f"{stem}-cold"


@dataclass(frozen=True)
class PredictedCheck:
    """A request under rule "predicted" waiting for the aquifer's answer to ``query`` (the check of
    one site); :meth:`PermitAuthority.resume` goes on with the answer."""

    req: m.PermitRequest
    envelope: dict[str, Any]
    period: int
    radius_m: float
    #: the ranked sites still to check after this one: (site number, warm, cold)
    sites: list[tuple[int, tuple[float, float], tuple[float, float]]]
    #: how many sites were drawn (the denial's sites tried)
    n_candidates: int
    #: the site asked about, and its wells
    site_no: int
    warm_xy_m: tuple[float, float]
    cold_xy_m: tuple[float, float]
    query: m.PermitCheck
    #: the checks sent for this request, this one included
    checked: int
    #: (value, well, period, site) of the best site's worst well so far
    closest: tuple[float, str, int, int] | None


@dataclass
class PermitAuthority:
    """Decides permit requests for one run (see the module doc)."""

    scenario: Scenario
    wells: list[PlacedWell] = field(default_factory=list)
    requested: int = 0
    granted: int = 0
    denied: int = 0
    denied_by_reason: collections.Counter[str] = field(default_factory=collections.Counter)
    decided: set[tuple[str, int]] = field(default_factory=set)
    #: rule "predicted": asks the aquifer (None: no aquifer, every such request is denied unchecked)
    check: PermitCheckFn | None = None
    #: "spacing" / "predicted"; None: the scenario's buildings.permit_rule
    rule: str | None = None
    #: rule "predicted": checks sent, and the wells denials named as harmed (count, largest value [K])
    checks_sent: int = 0
    harmed: collections.Counter[str] = field(default_factory=collections.Counter)
    harmed_max_k: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        r, v = self.scenario.design_radius_m, self.scenario.buildings.design_volume_m3
        if not self.wells:
            for s in self.scenario.sites:
                if s.warm_xy_m is not None and s.cold_xy_m is not None:  # pre-placed
                    (wx, wy), (cx, cy) = s.warm_xy_m, s.cold_xy_m
                    vw, vc = (x or v for x in s.existing_volume_m3)  # an area's existing wells: their own volumes
                    rw, rc = (self._radius_m(x) if x != v else r for x in (vw, vc))
                    self.wells.append(PlacedWell(s.warm_well_id, s.building_id, "warm", wx, wy, rw, 0, vw))
                    self.wells.append(PlacedWell(s.cold_well_id, s.building_id, "cold", cx, cy, rc, 0, vc))
        self.index = {s.building_id: s for s in self.scenario.sites}
        if self.rule is None:
            self.rule = self.scenario.buildings.permit_rule

    def _radius_m(self, volume_m3: float) -> float:
        """The design thermal radius of a well of ``volume_m3`` in this scenario's aquifer [m]."""
        a = self.scenario.aquifer
        return physics.thermal_radius_m(volume_m3, a.thickness_m, a.heat_capacity_j_per_m3_k)

    # -- queries
    def active_wells(self, period: int) -> list[PlacedWell]:
        return [w for w in self.wells if w.active_from <= period]

    def doublets_of(self, building_id: str) -> int:
        return sum(1 for w in self.wells if w.building_id == building_id and w.kind == "warm")

    def counts(self) -> dict[str, object]:
        out: dict[str, object] = dict(
            requested=self.requested,
            granted=self.granted,
            denied=self.denied,
            denied_by_reason=dict(self.denied_by_reason),
            rule=self.rule,
        )
        if self.rule == "predicted":
            out.update(
                checks_sent=self.checks_sent,
                harmed_wells=dict(self.harmed),
                harmed_max_k={w: round(v, 4) for w, v in self.harmed_max_k.items()},
            )
        return out

    # -- decisions
    def deny_invalid(self, agent_id: str, reason: str, envelope: dict[str, Any]) -> m.PermitReply:
        """The answer to a request that did not even parse (counted as requested and denied)."""
        self.requested += 1
        return self._deny(agent_id, -1, "invalid", f"invalid request: {reason}", envelope, 0)

    def _deny(
        self, agent_id: str, request_no: int, category: str, reason: str, envelope: dict[str, Any], tried: int
    ) -> m.PermitReply:
        self.denied += 1
        self.denied_by_reason[category] += 1
        return m.PermitReply(
            **envelope, agent_id=agent_id, request_no=request_no, granted=False, reason=reason[:256], sites_tried=tried
        )

    def decide(
        self,
        req: m.PermitRequest,
        envelope: dict[str, Any],
        period: int | None = None,
        warm_xy_m: tuple[float, float] | None = None,
        cold_xy_m: tuple[float, float] | None = None,
    ) -> m.PermitReply:
        """Grant or deny one request at ``period`` (default: the envelope's period), asking
        :attr:`check` for every site rule "predicted" sends to the aquifer.

        ``warm_xy_m`` / ``cold_xy_m``: check exactly these sites instead of
        drawing K random ones (hand-placed wells, tests).
        """
        out = self.begin(req, envelope, period, warm_xy_m, cold_xy_m)
        while isinstance(out, PredictedCheck):
            out = self.resume(out, self.check(out.query) if self.check is not None else None)
        return out

    def begin(
        self,
        req: m.PermitRequest,
        envelope: dict[str, Any],
        period: int | None = None,
        warm_xy_m: tuple[float, float] | None = None,
        cold_xy_m: tuple[float, float] | None = None,
    ) -> m.PermitReply | PredictedCheck:
        """:meth:`decide` up to the first question to the aquifer: the reply, or (rule
        "predicted") the :class:`PredictedCheck` whose ``query`` the aquifer must answer
        (:meth:`resume` goes on with its answer)."""
        self.requested += 1
        sc = self.scenario
        b = sc.buildings
        k = max(int(envelope.get("period", 0)) if period is None else period, 0)
        aid, no = req.agent_id, req.request_no
        if warm_xy_m is None and req.warm_xy_m is not None and req.cold_xy_m is not None:
            warm_xy_m, cold_xy_m = req.warm_xy_m, req.cold_xy_m
        refused = self._refuse(req, envelope)
        if refused is not None:
            return refused
        radius = self._radius_m(req.design_volume_m3)
        d, d_same = b.spacing_factor, b.same_kind_factor
        site = self.index[aid]
        lo, hi = b.margin_m, sc.aquifer.size_m - b.margin_m
        aquifer_box = (lo, hi, lo, hi)
        if warm_xy_m is not None and cold_xy_m is not None:
            for kind, xy in (("warm", warm_xy_m), ("cold", cold_xy_m)):
                if not inside(xy, aquifer_box):
                    return self._deny(
                        aid,
                        no,
                        "outside",
                        f"{kind} well ({xy[0]:.0f}, {xy[1]:.0f}) m is outside "
                        f"the aquifer's usable area [{lo:g}, {hi:g}] m",
                        envelope,
                        1,
                    )
            candidates = [((warm_xy_m[0], warm_xy_m[1]), (cold_xy_m[0], cold_xy_m[1]))]
        else:
            candidates = self._candidates(site, radius, d, no)
        last = "no site tried"
        box = site.plot_m or aquifer_box
        if self.rule == "predicted":
            named = warm_xy_m is not None and cold_xy_m is not None
            return self._begin_predicted(req, envelope, k, candidates, radius, box, named)
        for t, (w, c) in enumerate(candidates, start=1):
            if warm_xy_m is None and not (inside(w, box) and inside(c, box) and site.in_plot(w) and site.in_plot(c)):
                last = "site outside the plot"
                continue
            ok, why = check_site(self.wells, w, c, radius, d, d_same)
            if ok:
                return self._grant(req, envelope, k, w, c, radius, t)
            last = why
        return self._deny(
            aid,
            no,
            "spacing",
            f"no site among {len(candidates)} tried keeps the spacing policy "
            f"(d = {d:g}, d_same = {d_same:g} R_th); last: {last}",
            envelope,
            len(candidates),
        )

    def _refuse(self, req: m.PermitRequest, envelope: dict[str, Any]) -> m.PermitReply | None:
        """The denial of a request no site can help (unknown building, duplicate number, bad
        volumes, the doublet limit), or None; a request that is not a duplicate is marked decided."""
        sc, ad = self.scenario, self.scenario.adoption
        aid, no = req.agent_id, req.request_no
        if aid not in self.index:
            return self._deny(aid, no, "unknown", f"unknown building {aid!r} (not in scenario {sc.name})", envelope, 0)
        if (aid, no) in self.decided:
            return self._deny(aid, no, "duplicate", f"duplicate request {no} of {aid} (already answered)", envelope, 0)
        self.decided.add((aid, no))
        vol = req.design_volume_m3
        if not (math.isfinite(vol) and 0.0 < vol <= MAX_DESIGN_VOLUME_M3):
            return self._deny(
                aid,
                no,
                "invalid",
                f"design_volume_m3 = {vol}: allowed range (0, {MAX_DESIGN_VOLUME_M3:g}]",
                envelope,
                0,
            )
        for name in ("storage_volume_m3", "recovery_volume_m3"):
            v = getattr(req, name)
            if v is not None and not (math.isfinite(v) and v >= 0.0):
                return self._deny(aid, no, "invalid", f"{name} = {v}: allowed None or a number >= 0", envelope, 0)
        n = self.doublets_of(aid)
        if n >= ad.max_doublets:
            return self._deny(
                aid,
                no,
                "limit",
                f"{aid} has {n} doublets, the limit is adoption.max_doublets = {ad.max_doublets}",
                envelope,
                0,
            )
        return None

    def _grant(
        self,
        req: m.PermitRequest,
        envelope: dict[str, Any],
        k: int,
        w: tuple[float, float],
        c: tuple[float, float],
        radius: float,
        tried: int,
    ) -> m.PermitReply:
        aid, vol = req.agent_id, req.design_volume_m3
        warm_id, cold_id = doublet_well_ids(aid, self.doublets_of(aid) + 1)
        start = k + 1 + self.scenario.adoption.construction_delay_periods
        store, recover = self.expected_volumes_m3(req)
        self.wells.append(PlacedWell(warm_id, aid, "warm", w[0], w[1], radius, start, vol))
        self.wells.append(PlacedWell(cold_id, aid, "cold", c[0], c[1], radius, start, vol))
        if req.storage_volume_m3 is not None or req.recovery_volume_m3 is not None:
            # the building's doublets share its flow: the latest expectation holds for all of them
            self.wells = [
                dataclasses.replace(x, storage_volume_m3=store, recovery_volume_m3=recover)
                if x.building_id == aid
                else x
                for x in self.wells
            ]
        self.granted += 1
        return m.PermitReply(
            **envelope,
            agent_id=aid,
            request_no=req.request_no,
            granted=True,
            warm_well_id=warm_id,
            cold_well_id=cold_id,
            warm_xy_m=w,
            cold_xy_m=c,
            thermal_radius_m=radius,
            design_volume_m3=vol,
            active_from_period=start,
            sites_tried=tried,
        )

    def expected_volumes_m3(self, req: m.PermitRequest) -> tuple[float | None, float | None]:
        """The request's expected (storage, recovery) season volumes of each doublet, clipped to the
        permit's yearly volume (the MPC keeps a well within it); None where the request gave none."""
        limit = physics.yearly_volume_limit_m3(req.design_volume_m3, self.scenario.buildings.design_volume_tolerance)
        return tuple(  # type: ignore[return-value]
            None if v is None else min(float(v), limit) for v in (req.storage_volume_m3, req.recovery_volume_m3)
        )

    def clearance(self, building_id: str, w: tuple[float, float], c: tuple[float, float], radius: float) -> float:
        """The smallest distance from a site's wells to another building's well of the opposite kind [R̄]
        (infinite without such wells)."""
        out = math.inf
        for x in self.wells:
            if x.building_id == building_id:
                continue
            xy = c if x.kind == "warm" else w
            out = min(out, math.dist(xy, (x.x_m, x.y_m)) / (0.5 * (radius + (x.radius_m or radius))))
        return out

    def check_request(
        self, req: m.PermitRequest, envelope: dict[str, Any], k: int, w: tuple[float, float], c: tuple[float, float]
    ) -> m.PermitCheck:
        """The ``PermitCheck`` of one site: the candidate doublet and every permitted well on its design volume."""
        warm_id, cold_id = doublet_well_ids(req.agent_id, self.doublets_of(req.agent_id) + 1)
        start = k + 1 + self.scenario.adoption.construction_delay_periods
        doublet: tuple[tuple[str, Literal["warm", "cold"], tuple[float, float]], ...] = (
            (warm_id, "warm", w),
            (cold_id, "cold", c),
        )
        return permit_check(req, envelope, doublet, start, self.wells, self.expected_volumes_m3(req), self.scenario)

    def _begin_predicted(
        self,
        req: m.PermitRequest,
        envelope: dict[str, Any],
        k: int,
        candidates: list[tuple[tuple[float, float], tuple[float, float]]],
        radius: float,
        box: tuple[float, float, float, float],
        named: bool,
    ) -> m.PermitReply | PredictedCheck:
        """Rule "predicted" (see the module doc): screen and rank the sites, then the first check."""
        aid, no = req.agent_id, req.request_no
        f = PREDICTED_MIN_SPACING_FACTOR
        screened: list[tuple[float, int, tuple[float, float], tuple[float, float]]] = []
        last = "no site tried"
        outside_plot = too_close = 0
        for t, (w, c) in enumerate(candidates, start=1):
            plot = self.index[aid]
            if not named and not (inside(w, box) and inside(c, box) and plot.in_plot(w) and plot.in_plot(c)):
                outside_plot += 1
                continue
            ok, why = check_site(self.wells, w, c, radius, f, f)
            if not ok:
                too_close += 1
                last = why
                continue
            screened.append((-self.clearance(aid, w, c, radius), t, w, c))
        if not screened:
            return self._deny(
                aid,
                no,
                "min_distance",
                f"no site among {len(candidates)} tried has room (rule predicted): {outside_plot} outside the plot, "
                f"{too_close} closer than {f:g} R_th to another well" + (f"; last: {last}" if too_close else ""),
                envelope,
                len(candidates),
            )
        screened.sort()
        sites = [(t, w, c) for _, t, w, c in screened[:PREDICTED_MAX_CHECKS]]
        return self._check_next(req, envelope, k, radius, sites, len(candidates), 0, None)

    def _check_next(
        self,
        req: m.PermitRequest,
        envelope: dict[str, Any],
        k: int,
        radius: float,
        sites: list[tuple[int, tuple[float, float], tuple[float, float]]],
        n_candidates: int,
        checked: int,
        closest: tuple[float, str, int, int] | None,
    ) -> PredictedCheck:
        """The check of the first of ``sites`` (counted as sent)."""
        t, w, c = sites[0]
        query = self.check_request(req, envelope, k, w, c)
        self.checks_sent += 1
        return PredictedCheck(req, envelope, k, radius, sites[1:], n_candidates, t, w, c, query, checked + 1, closest)

    def resume(self, pending: PredictedCheck, rep: m.PermitCheckReply | None) -> m.PermitReply | PredictedCheck:
        """Rule "predicted" with the aquifer's answer to ``pending.query`` (None: no valid answer
        came): the grant, the next site's check, or the denial."""
        p = pending
        aid, no, t = p.req.agent_id, p.req.request_no, p.site_no
        limit = self.scenario.coordination.interaction_limit_k
        if rep is None:
            return self._deny(
                aid,
                no,
                "unchecked",
                f"the aquifer did not answer the permit check of site {t}: no permit without a prediction",
                p.envelope,
                t,
            )
        if rep.error:
            return self._deny(aid, no, "unchecked", f"the aquifer could not check site {t}: {rep.error}", p.envelope, t)
        mine = {x.well_id for x in p.query.candidates}
        harmed = [
            (v, wid, at)
            for wid, v, added, at in zip(rep.well_ids, rep.max_disturbance_k, rep.added_k, rep.at_period)
            if v > limit and (wid in mine or added > PREDICTED_ADDED_TOL_K)
        ]
        if not harmed:
            log.info("permit check of %s request %d: site %d keeps every well within %g K", aid, no, t, limit)
            return self._grant(p.req, p.envelope, p.period, p.warm_xy_m, p.cold_xy_m, p.radius_m, t)
        v, wid, at = max(harmed)
        log.info("permit check of %s request %d: site %d: %s would see %.3f K", aid, no, t, wid, v)
        closest = p.closest
        if closest is None or v < closest[0]:
            closest = (v, wid, at, t)
        if p.sites:
            return self._check_next(
                p.req, p.envelope, p.period, p.radius_m, p.sites, p.n_candidates, p.checked, closest
            )
        v, wid, at, t = closest
        self.harmed[wid] += 1
        self.harmed_max_k[wid] = max(self.harmed_max_k.get(wid, 0.0), v)
        return self._deny(
            aid,
            no,
            "predicted",
            f"no site among {p.checked} checked keeps every well within {limit:g} K for {PREDICTION_YEARS} years; "
            f"best (site {t}): well {wid} would see {v:.2f} K by period {at}",
            p.envelope,
            p.n_candidates,
        )

    def _candidates(
        self, site: BuildingSite, radius: float, d: float, request_no: int
    ) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """K seeded random doublet sites inside the building's plot."""
        sc = self.scenario
        lo, hi = sc.buildings.margin_m, sc.aquifer.size_m - sc.buildings.margin_m
        x0, x1, y0, y1 = site.plot_m or (lo, hi, lo, hi)
        rng = np.random.default_rng(np.random.SeedSequence([sc.seed, 0x9E41, site.index, request_no]))
        K = sc.adoption.site_tries
        wx = rng.uniform(x0, x1, K)
        wy = rng.uniform(y0, y1, K)
        if site.plot_ring_m is not None:  # an area's plot polygon: warm wells drawn inside it, not its box
            wx, wy = _inside_ring(rng, site, (x0, x1, y0, y1), wx, wy)
        ang = rng.uniform(0.0, 2.0 * math.pi, K)
        dist = rng.uniform(d * radius, PAIR_SPREAD * d * radius, K)
        cold = cold_wells_xy(np.stack([wx, wy], axis=1), ang, dist)
        out = []
        for i in range(K):
            w = (round(float(wx[i]), 2), round(float(wy[i]), 2))
            c = (round(float(cold[i, 0]), 2), round(float(cold[i, 1]), 2))
            out.append((w, c))
        return out


def permit_check(
    req: m.PermitRequest,
    envelope: dict[str, Any],
    doublet: tuple[tuple[str, Literal["warm", "cold"], tuple[float, float]], ...],
    start: int,
    permitted: list[PlacedWell],
    expected_m3: tuple[float | None, float | None],
    scenario: Scenario,
) -> m.PermitCheck:
    """The ``PermitCheck`` of a candidate ``doublet`` (id, kind, site) pumping from period
    ``start``, with every ``permitted`` well on its design volume; ``expected_m3``: the
    request's expected (storage, recovery) season volumes (the asking building's doublets
    take them too)."""
    aid, vol = req.agent_id, req.design_volume_m3
    default_v = scenario.buildings.design_volume_m3
    store, recover = expected_m3
    expects = store is not None or recover is not None
    cands = [
        m.PermitWell(
            well_id=i,
            building_id=aid,
            kind=kind,
            x_m=xy[0],
            y_m=xy[1],
            volume_m3=vol,
            active_from_period=start,
            storage_volume_m3=store,
            recovery_volume_m3=recover,
        )
        for i, kind, xy in doublet
    ]
    wells = []
    for x in permitted:
        # the asking building's doublets will share its flow with the new one
        mine = expects and x.building_id == aid
        wells.append(
            m.PermitWell(
                well_id=x.well_id,
                building_id=x.building_id,
                kind=x.kind,  # type: ignore[arg-type]
                x_m=x.x_m,
                y_m=x.y_m,
                volume_m3=x.volume_m3 if x.volume_m3 > 0 else default_v,
                active_from_period=x.active_from,
                storage_volume_m3=store if mine else x.storage_volume_m3,
                recovery_volume_m3=recover if mine else x.recovery_volume_m3,
            )
        )
    return m.PermitCheck(
        **envelope,
        agent_id=aid,
        request_no=req.request_no,
        candidates=cands,
        wells=wells,
        years=PREDICTION_YEARS,
        periods_per_step=PREDICTION_PERIODS_PER_STEP,
    )


def _inside_ring(
    rng: np.random.Generator,
    site: BuildingSite,
    box: tuple[float, float, float, float],
    wx: np.ndarray,
    wy: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The K points of (wx, wy) inside the site's plot polygon, the ones outside redrawn in its box (bounded)."""
    x0, x1, y0, y1 = box
    K = len(wx)
    keep = [(float(x), float(y)) for x, y in zip(wx, wy) if site.in_plot((float(x), float(y)))]
    for _ in range(20):
        if len(keep) >= K:
            break
        more = rng.uniform((x0, y0), (x1, y1), size=(4 * K, 2))
        keep += [(float(x), float(y)) for x, y in more if site.in_plot((float(x), float(y)))]
    if not keep:  # a sliver: the box's points, the plot test denies them
        return wx, wy
    keep = (keep * (K // len(keep) + 1))[:K]
    return np.array([p[0] for p in keep]), np.array([p[1] for p in keep])


def first_doublet_grants(scenario: Scenario, order: list[str] | None = None) -> list[str]:
    """The buildings that get a first doublet when each asks in turn (pure: a fresh authority).

    ``order``: the order in which the buildings ask (default: a permutation of the scenario's
    buildings seeded by its seed). Each asks with request numbers 0, 1, ... as an adopting
    building does, until it is granted a doublet or has been denied ``adoption.max_denials``
    times (at least once). Returns the granted buildings in the order they asked; the
    difference from the scenario's buildings is those the spacing rule keeps out.
    """
    sc = scenario
    if order is None:
        rng = np.random.default_rng(np.random.SeedSequence([sc.seed, 0x0DE5]))
        order = [sc.sites[i].building_id for i in rng.permutation(len(sc.sites))]
    pa = PermitAuthority(sc, rule="spacing")
    env: dict[str, Any] = dict(sender="coordinator", run_id="capacity", period=0, sim_time_h=0.0)
    granted = []
    for b in order:
        for no in range(max(1, sc.adoption.max_denials)):
            req = m.PermitRequest(
                **{**env, "sender": b},
                agent_id=b,
                request_no=no,
                design_volume_m3=sc.buildings.design_volume_m3,
            )
            if pa.decide(req, env).granted:
                granted.append(b)
                break
    return granted
