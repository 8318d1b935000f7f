"""The building agent: demand profiles, the ATES control model (paper eq. 1-3),
the MIQP model predictive controller (paper eq. 4, Algorithm 1) and the
agent process. Depends on ``grid`` only."""
