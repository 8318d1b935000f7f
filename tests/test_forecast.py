"""The field's own forecast (aquifer.forecast) and the coupling set made from it (coordinator.forecast).

* The forecast of two neighbouring doublets, made every quarter over three years from the
  field as it stands and the flows that will be applied, is scored against the field when
  it comes: the targets of the coordinated city (p95 <= 0.03 K one period ahead, <= 0.1 K
  at the horizon).
* The forecast with the model's own numerics (4 substeps, TVD) reproduces the model.
* The coupling set built from a forecast predicts the forecast exactly at the baseline and
  moves with the held energy of a source away from it; nothing of a later field enters.
"""

from __future__ import annotations

import numpy as np
import pytest

from aquifer.embedded import EmbeddedAquifer
from aquifer.forecast import Forecaster, forecast_field, opposite_parts
from aquifer.model import Well, box_aquifer
from aquifer.scenario_model import field_disturbance_k, source_group
from coordinator.algorithm import Interaction
from coordinator.constraints import CouplingSet, CouplingSettings, WellSet
from coordinator.forecast import PredictionScores, baseline_energy, coupling_from_forecast, prediction_errors
from grid.protocol import messages as m

H = 26
WELLS = (
    Well("a-warm", "a", 390.0, 500.0, kind="warm"),
    Well("a-cold", "a", 250.0, 500.0, kind="cold"),
    Well("b-warm", "b", 610.0, 500.0, kind="warm"),
    Well("b-cold", "b", 470.0, 500.0, kind="cold"),
)
TEMPS = {w.well_id: 16.0 if w.kind == "warm" else 8.0 for w in WELLS}


def _flows(k: int) -> dict[str, float]:
    """A seasonal doublet schedule: 26 weeks charging (warm wells inject), 26 discharging."""
    q = 60.0 * np.cos(2 * np.pi * (k + 0.5) / 52)
    return {w.well_id: (q if w.kind == "warm" else -q) * (1.0 if w.building_id == "a" else 0.8) for w in WELLS}


def _model() -> EmbeddedAquifer:
    spec = box_aquifer(1000.0, 20.0, wells=WELLS, name="two_doublets")
    return EmbeddedAquifer(spec, attribution={w.well_id: source_group(w.building_id, w.kind) for w in WELLS})


def _predicted(model: EmbeddedAquifer, k: int, reach_m: float | None = None, **kw) -> dict[str, np.ndarray]:
    fc = Forecaster(reach_m).forecast(model, [_flows(k + h) for h in range(H)], TEMPS, 168.0, **kw)
    parts = opposite_parts(fc, {w.well_id: w.building_id for w in WELLS}, {w.well_id: w.kind for w in WELLS})
    return {wid: np.abs(sum(p.values())) if p else np.zeros(H) for wid, p in parts.items()}


def _temps(flows: dict[str, float]) -> dict[str, float]:
    return {w: TEMPS[w] for w, q in flows.items() if q > 0}


@pytest.mark.parametrize("reach_m", [None, 250.0])
def test_forecasts_of_two_doublets_over_three_years_meet_the_targets_against_the_field(reach_m):
    """On the whole grid and on windows of 250 m around each group's wells (about 5 R_th)."""
    model = _model()
    predictions: dict[int, dict[str, list[float]]] = {}
    simulated: dict[int, dict[str, float]] = {}
    periods = 3 * 52
    for k in range(periods):
        if k % 13 == 0 and k + H <= periods:
            predictions[k] = {w: list(v) for w, v in _predicted(model, k, reach_m).items()}
        model.step(_flows(k), _temps(_flows(k)))
        simulated[k] = field_disturbance_k(model) or {}
    err = prediction_errors(predictions, simulated, [1, H])
    peak = max(max(v.values()) for v in simulated.values())
    assert peak > 0.3  # the doublets do disturb each other: the errors below are of a real signal
    assert err["h1"]["count"] >= 40 and err[f"h{H}"]["count"] >= 40
    assert err["h1"]["p95"] <= 0.03, err
    assert err[f"h{H}"]["p95"] <= 0.1, err


def test_the_forecast_with_the_models_own_numerics_is_the_model():
    model = _model()
    for k in range(40):
        model.step(_flows(k), _temps(_flows(k)))
    fc = forecast_field(
        model, [_flows(40 + h) for h in range(H)], TEMPS, 168.0, substeps=model.substeps, rtol=1e-11, dtype=np.float64
    )
    parts = opposite_parts(fc, {w.well_id: w.building_id for w in WELLS}, {w.well_id: w.kind for w in WELLS})
    pred = {wid: np.abs(sum(p.values())) for wid, p in parts.items()}
    for h in range(6):
        model.step(_flows(40 + h), _temps(_flows(40 + h)))
        field = field_disturbance_k(model) or {}
        assert max(abs(pred[w][h] - field[w]) for w in field) < 1e-6


def _forecast_message(free: float, part_b_cold: float) -> m.Forecast:
    """A forecast at a's warm well: b's cold group cools it by ``part_b_cold`` K on every step."""
    return m.Forecast(
        sender="aquifer",
        run_id="r",
        period=5,
        sim_time_h=840.0,
        steps=4,
        baseline_period=4,
        well_ids=["a-warm"],
        disturbance_k=[[free] * 4],
        sources=[m.ForecastSource(well=0, building_id="b", kind="cold", part_k=[-part_b_cold] * 4)],
    )


def test_the_coupling_from_a_forecast_predicts_it_at_the_baseline_and_moves_with_the_held_energy():
    ids = tuple(w.well_id for w in WELLS)
    base = Interaction(ids, tuple(w.building_id for w in WELLS), tuple(w.kind for w in WELLS), np.zeros((4, 4)))
    applied = {"a": [40.0] * 5, "b": [-40.0] * 5}  # b has been discharging: its cold well holds energy
    loss = {"a": 0.99, "b": 0.99}
    baseline = baseline_energy({"a": [10.0] * 8, "b": [-20.0] * 8}, ["a", "b"], 8)
    out = coupling_from_forecast(base, _forecast_message(0.3, 0.3), applied, baseline, loss, 0.5, 0.5, horizon=8)
    it = out.interaction
    assert it.g_steps_k_per_gj is not None and it.g_steps_k_per_gj.shape == (4, 4, 4)
    settings = CouplingSettings(interaction_limit_k=0.5, balance=False)
    ws = WellSet.from_interaction(
        it.well_ids, it.building_ids, it.kinds, it.g_k_per_gj, ["a", "b"], it.offset_k, it.g_steps_k_per_gj
    )
    cs = CouplingSet(["a", "b"], ws, 8, settings)
    cs.set_period(5, loss, applied)
    at_base = cs.evaluate(baseline).disturbance_k[0]
    assert at_base[:4] == pytest.approx([0.3] * 4, abs=1e-12)  # the forecast itself
    assert np.all(at_base[4:] == 0.0)  # beyond the forecast's steps nothing is predicted
    more = {"a": baseline["a"], "b": baseline["b"] * 2.0}  # b discharges twice as hard: its cold well holds more
    assert cs.evaluate(more).disturbance_k[0, 3] > 0.3 + 0.05
    less = {"a": baseline["a"], "b": np.zeros(8)}
    assert cs.evaluate(less).disturbance_k[0, 3] < 0.3


def test_prediction_errors_score_each_lead_time_against_the_state_it_predicts():
    decisions = {3: {"w": [0.10, 0.20, 0.30]}, 4: {"w": [0.25, 0.35, 0.40]}}
    simulated = {3: {"w": 0.12}, 4: {"w": 0.21}, 5: {"w": 0.33}, 6: {"w": 0.5}}
    err = prediction_errors(decisions, simulated, [1, 3])
    assert err["h1"]["count"] == 2 and err["h1"]["max"] == pytest.approx(0.04)
    assert err["h3"]["count"] == 2 and err["h3"]["max"] == pytest.approx(0.1)


def test_prediction_scores_kept_as_the_states_come_are_the_errors_of_the_whole_run():
    """The coordinator scores its predictions every period as states arrive (PredictionScores):
    at the end that is prediction_errors over the whole run."""
    rng = np.random.default_rng(3)
    decisions = {k: {w: list(rng.uniform(0, 0.5, 4)) for w in ("a", "b")} for k in range(10)}
    simulated_all = {p: {w: float(rng.uniform(0, 0.5)) for w in ("a", "b")} for p in range(12)}
    scores = PredictionScores((1, 4))
    simulated: dict[int, dict[str, float]] = {}
    for p in range(12):
        simulated[p] = simulated_all[p]
        scores.update({k: v for k, v in decisions.items() if k <= p}, simulated)
        # a Decision is scored at lead time h once the state it predicts exists, and only then
        assert sorted(scores.errors[1]) == list(range(min(p, 9) + 1))
        assert sorted(scores.errors[4]) == list(range(max(0, min(p - 3, 9) + 1)))
    assert scores.summary() == prediction_errors(decisions, simulated_all, [1, 4])
