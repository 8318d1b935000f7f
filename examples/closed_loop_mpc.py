"""Closed-loop MPC of one building's ATES doublet, in one process (no Zenoh).

Algorithm 1 of Rostampour et al. (2016) with the ``paper2016`` preset and
the paper's artificial demand profile: each week the MIQP (paper eq. 4) is
solved over the next N weeks of the forecast, the first move is applied to
the storage model and the loop moves one week on (what ``grid mpc`` does,
without writing files or plotting).

Prints the run's figures: the share of the warm-season surplus the ATES does
not absorb and of the cold-season heat demand it does not cover (relative
gaps, 0 = all of it), the energy left to the backup [GJ], the electricity
used [GJ], the final stored energy [GJ], the median solve time [ms] and the
solver statuses. One year (52 weeks, the preset's 45-week horizon) takes a
few seconds; as in the paper, the ATES absorbs the warm-season surplus
almost entirely (gap below 1 %).
"""

import time

from agents import PAPER2016, MpcController, paper_profile, run_closed_loop

WEEKS = 52
HORIZON_WEEKS = 45  # the preset's N

t0 = time.perf_counter()
controller = MpcController(PAPER2016, horizon=HORIZON_WEEKS)
# the paper's artificial profile from early April: surplus heat (< 0) in summer, heat demand (> 0)
# in winter [GJ/week], long enough for the last forecast window
demand_gj = paper_profile(WEEKS + HORIZON_WEEKS - 1)
result = run_closed_loop(PAPER2016, demand_gj, WEEKS, controller=controller)
s = result.summary()

print(
    f"preset={s['preset']} weeks={s['weeks']} horizon={s['horizon']} "
    f"warm_weeks={s['warm_weeks']} cold_weeks={s['cold_weeks']}"
)
print(f"warm_season_rel_gap={s['warm_season_rel_gap']:.4g} cold_season_rel_gap_qth={s['cold_season_rel_gap_qth']:.4g}")
print(
    f"backup_total_gj={s['backup_total_gj']:.4g} electricity_total_gj={s['electricity_total_gj']:.4g} "
    f"q_s_final_gj={s['q_s_final_gj']:.4g}"
)
print(
    f"solve_ms_median={s['solve_ms_median']:.1f} status_counts={s['status_counts']} "
    f"wall_s={time.perf_counter() - t0:.1f}"
)
