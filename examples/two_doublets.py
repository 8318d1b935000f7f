"""Two ATES doublets placed close together in one aquifer, stepped week by week.

Building A's warm well is 90 m from building B's cold well in the paper's
1000 m x 1000 m x 20 m confined aquifer (:func:`aquifer.paper_aquifer`, 10 m
cells). The embedded solver (:class:`aquifer.EmbeddedAquifer`) runs 26 weeks
of storage (each doublet pumps from its cold well into its warm well, 16 °C
injected), then 13 weeks of recovery (warm well to cold well, 8 °C
injected), with the temperature field split by where the heat came from
(``set_attribution``: one source group per building).

Prints, every 4 weeks, the temperature disturbance building A causes at B's
cold well and building B causes at A's warm well [K] (the part of the ΔT at
that well made by the other building's injections), then the largest of each
and the model's worst energy-balance error. Runs in a few seconds. A's heat
reaches B's cold well while B pumps from it in summer (a few tenths of a K);
B's cold reaches A's warm well much less. Last, the coordinator's linear
estimate of the first figure (:func:`aquifer.interaction_matrix`: G [K per GJ]
times the energy A stored in summer [GJ]), for the same wells.
"""

from aquifer import EmbeddedAquifer, Well, interaction_matrix, paper_aquifer

SUMMER_WEEKS, WINTER_WEEKS = 26, 13
FLOW_A_M3_PER_H, FLOW_B_M3_PER_H = 25.0, 35.0
WARM_C, COLD_C = 16.0, 8.0

wells = (
    Well("A-warm", "A", 400.0, 500.0, kind="warm"),
    Well("A-cold", "A", 400.0, 340.0, kind="cold"),
    Well("B-cold", "B", 490.0, 500.0, kind="cold"),
    Well("B-warm", "B", 490.0, 660.0, kind="warm"),
)
spec = paper_aquifer(10.0, wells=wells)
model = EmbeddedAquifer(spec)
model.set_attribution({w.well_id: w.building_id for w in wells})

worst = {"A at B-cold": 0.0, "B at A-warm": 0.0}
for week in range(SUMMER_WEEKS + WINTER_WEEKS):
    sign = 1.0 if week < SUMMER_WEEKS else -1.0  # summer: cold -> warm well, winter: back
    flows, temps = {}, {}
    for b, q in (("A", FLOW_A_M3_PER_H), ("B", FLOW_B_M3_PER_H)):
        flows[f"{b}-warm"], flows[f"{b}-cold"] = sign * q, -sign * q
        temps[f"{b}-warm" if sign > 0 else f"{b}-cold"] = WARM_C if sign > 0 else COLD_C
    model.step(flows, temps)
    a_at_b = model.attributed_delta_t_k("B-cold")["A"]
    b_at_a = model.attributed_delta_t_k("A-warm")["B"]
    worst["A at B-cold"] = max(worst["A at B-cold"], a_at_b, key=abs)
    worst["B at A-warm"] = max(worst["B at A-warm"], b_at_a, key=abs)
    if (week + 1) % 4 == 0:
        print(f"week {week + 1}: disturbance_A_at_B_cold_k={a_at_b:.4g} disturbance_B_at_A_warm_k={b_at_a:.4g}")
print(
    f"max_disturbance_A_at_B_cold_k={worst['A at B-cold']:.4g} max_disturbance_B_at_A_warm_k={worst['B at A-warm']:.4g}"
)
print(
    f"max_energy_balance_error={model.max_energy_balance_error:.2e} "
    f"max_attribution_error_k={model.max_attribution_error_k:.2e}"
)
# the coordinator's linear model: G [K per GJ] from unit-response runs, times the energy A stored
volume_a_m3 = FLOW_A_M3_PER_H * SUMMER_WEEKS * 168.0
ids, g = interaction_matrix(spec, volume_m3=volume_a_m3, season_h=SUMMER_WEEKS * 168.0)
p = spec.properties
energy_a_gj = p.water_heat_capacity_j_per_m3_k * volume_a_m3 * (WARM_C - p.ambient_temp_c) / 1e9
print(
    f"linear_model: G_B_cold_A_warm_k_per_gj={g[ids.index('B-cold'), ids.index('A-warm')]:.4g} "
    f"energy_A_gj={energy_a_gj:.4g} disturbance_k={g[ids.index('B-cold'), ids.index('A-warm')] * energy_a_gj:.4g}"
)
