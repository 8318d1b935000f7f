"""Where the coordination algorithm plugs into the period cycle.

The period machinery (:mod:`coordinator.cycle`) owns the transport, the
deadlines, the agent set and the messages. An algorithm only sees plans and
answers with either another round or a decision:

.. code-block:: python

    class MyAlgorithm:
        name = "mine"
        def start_period(self, ctx: PeriodContext) -> None: ...
        def on_plans(self, rnd: RoundInput) -> RoundRequest | DecisionDraft: ...

* ``start_period`` is called once per period before the clock goes out,
  with the period's context (agents, horizon, interaction coefficients from
  the aquifer, the last aquifer state, the cumulative net energy, limits).
* ``on_plans`` is called after each round's plans are in (round 0 = the
  agents' own plans after the clock). Returning a :class:`RoundRequest`
  sends a ``Round`` message (targets / duals / rho, or ``fix_binaries``) and
  the agents re-solve; returning a :class:`DecisionDraft` ends the period.
  When ``rnd.final`` is true (the round limit is reached) the algorithm must
  decide; a RoundRequest then is overridden by accepting the plans as they are.

Missing agents (no plan by the round deadline) are already replaced in
``rnd.plans`` by their last valid plan shifted one period, or a zero-flow
plan, and listed in ``rnd.missing``.

:class:`AcceptPlans` is the default: accept the agents' plans as they are
(no coupling enforcement). ``admm`` (:mod:`coordinator.admm`) and
``centralized`` (:mod:`coordinator.centralized`) enforce the coupling
constraints (docs/coordination.md); :mod:`coordinator.registry` makes one by
its name. An algorithm with a true
``wants_problems_at_clock`` attribute gets every agent's local problem with
the round-0 plans (``Clock.want_problem``); a :class:`RoundRequest` with
``want_problem`` asks for it in that round.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from coordinator.constraints import CouplingSettings, HeldState
from grid.protocol.messages import AquiferState, InteractionReply, Plan


@dataclass(frozen=True)
class Interaction:
    """Interaction coefficients from the aquifer: G[j, i] [K per GJ stored at well i]."""

    well_ids: tuple[str, ...]
    building_ids: tuple[str, ...]
    kinds: tuple[str, ...]
    g_k_per_gj: np.ndarray
    #: the disturbance the coefficients do not carry: per well [K] (coordinator.correction, added
    #: to every step) or per well and step, shape (wells, N) (coordinator.forecast)
    offset_k: tuple[float, ...] | np.ndarray | None = None
    #: per-step sensitivities from the field's forecast, shape (H, wells, wells) [K/GJ] per well
    #: (coordinator.forecast); None: the static G on every step
    g_steps_k_per_gj: np.ndarray | None = None

    @classmethod
    def of_reply(cls, rep: InteractionReply) -> Interaction:
        """The coefficients of the aquifer's ``InteractionReply`` (G dense, in its well order)."""
        return cls(tuple(rep.well_ids), tuple(rep.building_ids), tuple(rep.kinds), rep.g_dense_k_per_gj())


#: The scenario's coupling limits are the constraint settings themselves (one
#: class, validated there); the old name stays for the callers that use it.
CouplingLimits = CouplingSettings


@dataclass(frozen=True)
class PeriodContext:
    period: int
    sim_time_h: float
    period_h: float
    horizon: int
    agents: tuple[str, ...]
    max_rounds: int
    limits: CouplingSettings
    interaction: Interaction | None = None
    aquifer: AquiferState | None = None
    #: sum over agents and past periods of the applied B*u [GJ]
    cumulative_net_energy_gj: float = 0.0
    #: per agent, applied B*u of past periods [GJ] (oldest first; one entry per
    #: period, 0 where the agent applied nothing)
    applied_energy_gj: dict[str, list[float]] = field(default_factory=dict)
    #: held energies now and their shares from measured temperatures (coordinator.held); None:
    #: the applied history's recursion with the nominal shares
    held: HeldState | None = None


@dataclass(frozen=True)
class RoundInput:
    round: int
    plans: dict[str, Plan]
    missing: frozenset[str]
    final: bool


@dataclass(frozen=True)
class RoundRequest:
    """Ask the agents to re-solve (ADMM sharing form, see grid.protocol.messages.Round)."""

    rho: float
    targets_gj: dict[str, list[float]] = field(default_factory=dict)
    duals_gj: dict[str, list[float]] = field(default_factory=dict)
    fix_binaries: bool = False
    primal_residual: float = 0.0
    dual_residual: float = 0.0
    #: the agents attach their local problem (standard form) to their answers
    want_problem: bool = False


@dataclass(frozen=True)
class DecisionDraft:
    """The accepted first moves (and the figures that go into the Decision)."""

    accepted_u_m3_per_h: dict[str, float]
    accepted_energy_gj: dict[str, list[float]] = field(default_factory=dict)
    primal_residual: float = 0.0
    dual_residual: float = 0.0
    coupling_feasible: bool = True
    note: str = ""
    max_planned_disturbance_k: float = 0.0
    #: no coordinated answer: a safe fallback was applied (said in ``note``)
    fallback: bool = False
    #: the coupling could not be met: the least-violating plans were applied
    least_violating: bool = False
    #: sum of the accepted plans' local costs over the horizon, when known
    planned_cost: float | None = None
    #: the centralized optimum of the same period, when the algorithm computed it
    reference_cost: float | None = None
    reference_ms: float = 0.0


@runtime_checkable
class CoordinationAlgorithm(Protocol):
    name: str

    def start_period(self, ctx: PeriodContext) -> None: ...

    def on_plans(self, rnd: RoundInput) -> RoundRequest | DecisionDraft: ...


def accept_as_is(plans: dict[str, Plan], note: str = "") -> DecisionDraft:
    """Every agent applies the first move of its own plan."""
    return DecisionDraft(
        accepted_u_m3_per_h={a: float(p.u_m3_per_h[0]) for a, p in plans.items()},
        accepted_energy_gj={a: list(p.energy_in_gj) for a, p in plans.items()},
        note=note,
    )


class AcceptPlans:
    """Default algorithm: no coordination rounds, accept the plans as they are."""

    name = "accept"

    def __init__(self) -> None:
        self.ctx: PeriodContext | None = None

    def start_period(self, ctx: PeriodContext) -> None:
        self.ctx = ctx

    def on_plans(self, rnd: RoundInput) -> RoundRequest | DecisionDraft:
        return accept_as_is(rnd.plans)


class CoordinationSection(Protocol):
    """The settings of the scenario's ``[coordination]`` section an algorithm reads."""

    @property
    def rho(self) -> float: ...
    @property
    def fix_binaries_after(self) -> int: ...
    @property
    def central_mip_gap(self) -> float: ...
    @property
    def central_time_limit_s(self) -> float: ...
    @property
    def compare_centralized(self) -> bool: ...
    @property
    def finish_greedy_max_agents(self) -> int: ...
    @property
    def neighbourhood_buildings(self) -> int: ...
