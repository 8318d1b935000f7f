"""An agent's local optimisation problem in solver-neutral conic standard form.

The coordinator must never import the agents' code (README, Layout), yet in
centralized mode it solves all buildings' MIQPs as one problem, and the ADMM
finish solves their fixed-binary remainder. So an agent ships its problem as
*data*: the canonical matrices cvxpy itself hands to a conic solver, taken
from the agent's own (DPP) problem at this period's parameter values, plus
which columns are the pump flows. Nothing of the ATES formulation is written
twice; the coordinator only stacks matrices and adds its coupling rows.

The form (all numbers finite; energies in the agent's unit, GJ)::

    minimize    objective_scale * (c @ x + offset)
    subject to  b - A @ x  in  K = {0}^n_eq  x  R+^n_leq  x  SOC(soc_dims[0]) x ...
                lb[k] <= x[k] <= ub[k]        for the listed bounded columns
                x[bool_cols] in {0, 1}
    flow u_k [m3/h]             = x[flow_cols[k]]            k = 0..N-1
    energy_in_k [GJ] (= B u_k)  = energy_per_flow_gj * x[flow_cols[k]]

``A`` travels as CSR (``a_indptr``, ``a_indices``, ``a_data``); a second-order
cone block of size m holds rows (t, v) with ``t >= ||v||``. ``bool_values`` are
the binaries of the agent's latest solution (same order as ``bool_cols``):
fixing them turns the problem convex (the ADMM finish). ``bool_labels`` name
each binary column after the plan field and step it is, e.g. ``"s_h[0]"``
(``Plan.s_h[0]``), so binaries can also be read off any plan.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
from numpy.typing import ArrayLike
from pydantic import BaseModel, ConfigDict, Field, model_validator

from grid.errors import MessageError

if TYPE_CHECKING:  # imported where used: a building process needs scipy only once it ships a problem
    import scipy.sparse as sp

_Count = Annotated[int, Field(ge=0)]
_Col = Annotated[int, Field(ge=0)]


class LocalProblem(BaseModel):
    """Standard form of one agent's period problem (see module doc)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    n_cols: Annotated[int, Field(ge=1)]
    a_indptr: list[_Count]
    a_indices: list[_Col]
    a_data: list[float]
    b: list[float]
    c: list[float]
    offset: float = 0.0
    #: multiply (c @ x + offset) by this to get the cost in the agent's cost units
    objective_scale: Annotated[float, Field(gt=0.0)] = 1.0
    n_eq: _Count
    n_leq: _Count
    soc_dims: list[Annotated[int, Field(ge=1)]] = Field(default_factory=list)
    lb_cols: list[_Col] = Field(default_factory=list)
    lb_vals: list[float] = Field(default_factory=list)
    ub_cols: list[_Col] = Field(default_factory=list)
    ub_vals: list[float] = Field(default_factory=list)
    bool_cols: list[_Col] = Field(default_factory=list)
    bool_values: list[Annotated[int, Field(ge=0, le=1)]] = Field(default_factory=list)
    bool_labels: list[Annotated[str, Field(max_length=32, pattern=r"^[a-z_]+\[\d+\]$")]] = Field(default_factory=list)
    flow_cols: list[_Col] = Field(min_length=1)
    energy_per_flow_gj: Annotated[float, Field(gt=0.0)]

    @model_validator(mode="after")
    def _shapes(self) -> LocalProblem:
        rows = len(self.b)
        if len(self.a_indptr) != rows + 1:
            raise MessageError(f"a_indptr has {len(self.a_indptr)} entries, expected len(b) + 1 = {rows + 1}")
        if self.a_indptr[0] != 0 or self.a_indptr[-1] != len(self.a_indices) or len(self.a_indices) != len(self.a_data):
            raise MessageError("a_indptr / a_indices / a_data do not describe one CSR matrix")
        if any(q < p for p, q in zip(self.a_indptr, self.a_indptr[1:])):
            raise MessageError("a_indptr is not non-decreasing")
        if self.n_eq + self.n_leq + sum(self.soc_dims) != rows:
            raise MessageError(
                f"n_eq + n_leq + sum(soc_dims) = {self.n_eq + self.n_leq + sum(self.soc_dims)} != {rows} rows"
            )
        if len(self.c) != self.n_cols:
            raise MessageError(f"c has {len(self.c)} entries, expected n_cols = {self.n_cols}")
        for name in ("a_indices", "lb_cols", "ub_cols", "bool_cols", "flow_cols"):
            cols = getattr(self, name)
            if cols and max(cols) >= self.n_cols:
                raise MessageError(f"{name} holds a column >= n_cols = {self.n_cols}")
        for cols, vals in (("lb_cols", "lb_vals"), ("ub_cols", "ub_vals")):
            if len(getattr(self, cols)) != len(getattr(self, vals)):
                raise MessageError(f"{cols} and {vals} differ in length")
        for name in ("bool_values", "bool_labels"):
            if getattr(self, name) and len(getattr(self, name)) != len(self.bool_cols):
                raise MessageError(f"{name} must be empty or match bool_cols")
        return self

    @property
    def horizon(self) -> int:
        return len(self.flow_cols)

    def binaries_of(self, fields: dict[str, list[int]]) -> np.ndarray | None:
        """The binary columns' values read off plan fields by ``bool_labels``
        (e.g. ``{"s_h": plan.s_h, "s_n": plan.s_n}``); None when not labelled."""
        if not self.bool_labels:
            return None
        out = np.empty(len(self.bool_labels))
        for i, label in enumerate(self.bool_labels):
            name, k = label[:-1].split("[")
            values = fields.get(name)
            if values is None or int(k) >= len(values):
                return None
            out[i] = 1.0 if float(values[int(k)]) >= 0.5 else 0.0
        return out

    def arrays(self) -> ProblemArrays:
        """The numpy / scipy view (validated again: finite, consistent)."""
        import scipy.sparse as sp

        a = sp.csr_matrix(
            (
                np.asarray(self.a_data, dtype=float),
                np.asarray(self.a_indices, dtype=np.int64),
                np.asarray(self.a_indptr, dtype=np.int64),
            ),
            shape=(len(self.b), self.n_cols),
        )
        lb = np.full(self.n_cols, -np.inf)
        ub = np.full(self.n_cols, np.inf)
        lb[np.asarray(self.lb_cols, dtype=np.int64)] = self.lb_vals
        ub[np.asarray(self.ub_cols, dtype=np.int64)] = self.ub_vals
        if np.any(lb > ub):
            k = int(np.flatnonzero(lb > ub)[0])
            raise MessageError(f"local problem: column {k} has lower bound {lb[k]} > upper bound {ub[k]}")
        return ProblemArrays(
            a=a,
            b=np.asarray(self.b, dtype=float),
            c=np.asarray(self.c, dtype=float),
            offset=float(self.offset),
            objective_scale=float(self.objective_scale),
            n_eq=self.n_eq,
            n_leq=self.n_leq,
            soc_dims=tuple(self.soc_dims),
            lb=lb,
            ub=ub,
            bool_cols=np.asarray(self.bool_cols, dtype=np.int64),
            bool_values=np.asarray(self.bool_values, dtype=float),
            flow_cols=np.asarray(self.flow_cols, dtype=np.int64),
            energy_per_flow_gj=float(self.energy_per_flow_gj),
        )


@dataclass(frozen=True)
class ProblemArrays:
    """:class:`LocalProblem` as arrays (``lb``/``ub`` dense with +-inf)."""

    a: sp.csr_matrix
    b: np.ndarray
    c: np.ndarray
    offset: float
    objective_scale: float
    n_eq: int
    n_leq: int
    soc_dims: tuple[int, ...]
    lb: np.ndarray
    ub: np.ndarray
    bool_cols: np.ndarray
    bool_values: np.ndarray
    flow_cols: np.ndarray
    energy_per_flow_gj: float

    @property
    def n_cols(self) -> int:
        return int(self.c.size)


def from_conic_data(
    a: Any,
    b: ArrayLike,
    c: ArrayLike,
    offset: float,
    n_eq: int,
    n_leq: int,
    soc_dims: Iterable[int],
    lb: ArrayLike | None,
    ub: ArrayLike | None,
    bool_cols: Iterable[int],
    bool_values: Iterable[float],
    flow_cols: Iterable[int],
    energy_per_flow_gj: float,
    objective_scale: float = 1.0,
    bool_labels: Iterable[str] = (),
) -> LocalProblem:
    """Build the message part from conic solver data (dense bounds with +-inf allowed)."""
    import scipy.sparse as sp

    a = sp.csr_matrix(a)
    a.sum_duplicates()
    a.sort_indices()
    n = a.shape[1]
    lb = np.full(n, -np.inf) if lb is None else np.asarray(lb, dtype=float)
    ub = np.full(n, np.inf) if ub is None else np.asarray(ub, dtype=float)
    lo = np.flatnonzero(np.isfinite(lb))
    hi = np.flatnonzero(np.isfinite(ub))
    bool_ids = [int(j) for j in bool_cols]
    return LocalProblem(
        n_cols=n,
        a_indptr=a.indptr.tolist(),
        a_indices=a.indices.tolist(),
        a_data=a.data.tolist(),
        b=np.asarray(b, dtype=float).tolist(),
        c=np.asarray(c, dtype=float).tolist(),
        offset=float(offset),
        objective_scale=float(objective_scale),
        n_eq=int(n_eq),
        n_leq=int(n_leq),
        soc_dims=[int(s) for s in soc_dims],
        lb_cols=lo.tolist(),
        lb_vals=lb[lo].tolist(),
        ub_cols=hi.tolist(),
        ub_vals=ub[hi].tolist(),
        bool_cols=bool_ids,
        bool_values=[int(round(float(v))) for v in bool_values],
        bool_labels=list(bool_labels),
        flow_cols=[int(j) for j in flow_cols],
        energy_per_flow_gj=float(energy_per_flow_gj),
    )


__all__ = ["LocalProblem", "ProblemArrays", "from_conic_data"]
