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
(no coupling enforcement). Issue-level algorithms (ADMM, ...) implement the
same two methods.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from grid.messages import AquiferState, Plan


@dataclass(frozen=True)
class Interaction:
    """Interaction coefficients from the aquifer: G[j, i] [K per GJ stored at well i]."""

    well_ids: tuple[str, ...]
    building_ids: tuple[str, ...]
    kinds: tuple[str, ...]
    g_k_per_gj: np.ndarray


@dataclass(frozen=True)
class CouplingLimits:
    interaction_limit_k: float
    balance_window_periods: int
    balance_tolerance_gj: float


@dataclass(frozen=True)
class PeriodContext:
    period: int
    sim_time_h: float
    period_h: float
    horizon: int
    agents: tuple[str, ...]
    max_rounds: int
    limits: CouplingLimits
    interaction: Interaction | None = None
    aquifer: AquiferState | None = None
    #: sum over agents and past periods of the applied B*u [GJ]
    cumulative_net_energy_gj: float = 0.0
    #: per agent, applied B*u of past periods [GJ] (oldest first)
    applied_energy_gj: dict[str, list[float]] = field(default_factory=dict)


@dataclass(frozen=True)
class RoundInput:
    round: int
    plans: dict[str, Plan]
    missing: frozenset[str]
    final: bool


@dataclass(frozen=True)
class RoundRequest:
    """Ask the agents to re-solve (ADMM sharing form, see grid.messages.Round)."""

    rho: float
    targets_gj: dict[str, list[float]] = field(default_factory=dict)
    duals_gj: dict[str, list[float]] = field(default_factory=dict)
    fix_binaries: bool = False
    primal_residual: float = 0.0
    dual_residual: float = 0.0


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


def make_algorithm(name: str) -> CoordinationAlgorithm:
    """The algorithm named in the scenario's ``coordination.algorithm``."""
    from grid.errors import ConfigError

    registry = {"accept": AcceptPlans}
    try:
        return registry[name]()
    except KeyError:
        raise ConfigError("coordination.algorithm", name, "one of " + ", ".join(sorted(registry))) from None
