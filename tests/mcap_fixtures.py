"""MCAP files for the replay/inspect/views tests and the replay benchmark.

:func:`synthetic_run` produces the message sequence of a grid run from real
:mod:`grid.protocol.messages` objects (the lockstep cycle of docs/protocol.md: clock,
plans, rounds with re-plans, decision, applied, aquifer state and field),
with permits as in the Section 3 city: every building asks for a doublet
before period 0 and is granted, except the last one (``late_from_period``),
which is denied first and granted later, so its wells are built mid-run;
:func:`write_mcap` writes it by the recorder's convention: one channel per
key expression, ``json`` message encoding, one ``jsonschema`` schema per
message type named by its TYPE, ``log_time`` = receive time,
``publish_time`` = ``wall_time_ns``, a per-channel sequence, small chunks.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from grid.protocol import messages as m

#: Start of the synthetic wall clock (2026-01-01T00:00:00Z) [ns].
T0_NS = 1_767_225_600_000_000_000
#: Design volume and thermal radius of the synthetic doublets (R_th of 100 000 m³ over 20 m) [m³], [m].
DESIGN_VOLUME_M3 = 100_000.0
DESIGN_RADIUS_M = 50.9
#: Why the late building's first request is denied.
DENIAL_REASON = "no site among 40 tried keeps the spacing policy (d = 3, d_same = 1 R_th)"


def replay_cli(argv: list[str]) -> int:
    """``grid replay|inspect ...`` through the sub-parsers :mod:`grid.cli.replay` registers; the CLI's exit code."""
    from grid.cli import replay as cli
    from grid.errors import GridError

    parser = argparse.ArgumentParser(prog="grid")
    sub = parser.add_subparsers(dest="command")
    cli.register(sub)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except GridError as exc:
        print(f"grid {args.command}: error: {exc}", file=sys.stderr)
        return 2


def building_ids(n: int) -> list[str]:
    return [f"b{i + 1:02d}" for i in range(n)]


def synthetic_run(
    run_id: str = "synth",
    *,
    buildings: int = 3,
    periods: int = 4,
    horizon: int = 8,
    max_rounds: int = 2,
    field_every: int = 1,
    field_shape: tuple[int, int] = (20, 20),
    extent_m: tuple[float, float, float, float] = (0.0, 1000.0, 0.0, 1000.0),
    step_ns: int = 200_000,
    seed: int = 7,
    late_from_period: int | None = 1,
) -> Iterator[tuple[str, m.Message]]:
    """Yield ``(key, message)`` in publication order, wall times increasing by ``step_ns``.

    ``late_from_period``: the last building's first request is denied and its
    second one (in the period before) granted, so its doublet is built and
    listed in ``AquiferState.wells`` from this period on (None, or fewer than
    two buildings or periods: every doublet from period 0).
    """
    rng = np.random.default_rng(seed)
    keys = m.Keys(run_id)
    bids = building_ids(buildings)
    clock = [T0_NS]

    def env(sender: str, period: int) -> dict:
        clock[0] += step_ns
        return dict(
            sender=sender, run_id=run_id, period=period, sim_time_h=168.0 * max(period, 0), wall_time_ns=clock[0]
        )

    x0, x1, y0, y1 = extent_m
    pos = {
        b: (x0 + (x1 - x0) * (0.15 + 0.7 * (i % 4) / 3), y0 + (y1 - y0) * (0.2 + 0.6 * (i // 4) / 2))
        for i, b in enumerate(bids)
    }
    late = bids[-1] if late_from_period is not None and 1 <= late_from_period < periods and len(bids) > 1 else None
    active_from = {b: (late_from_period if b == late else 0) for b in bids}

    def grant(b: str, period: int, request_no: int):
        bx, by = pos[b]
        yield (
            keys.permit_request(b),
            m.PermitRequest(**env(b, period), agent_id=b, request_no=request_no, design_volume_m3=DESIGN_VOLUME_M3),
        )
        yield (
            keys.permit_reply(b),
            m.PermitReply(
                **env("coord", period),
                agent_id=b,
                request_no=request_no,
                granted=True,
                warm_well_id=f"{b}-warm",
                cold_well_id=f"{b}-cold",
                warm_xy_m=(bx, by),
                cold_xy_m=(bx + 150.0, by),
                thermal_radius_m=DESIGN_RADIUS_M,
                active_from_period=active_from[b],
                sites_tried=2,
            ),
        )

    for b in bids:
        if b == late:
            yield (
                keys.permit_request(b),
                m.PermitRequest(**env(b, -1), agent_id=b, request_no=0, design_volume_m3=DESIGN_VOLUME_M3),
            )
            yield (
                keys.permit_reply(b),
                m.PermitReply(
                    **env("coord", -1), agent_id=b, request_no=0, granted=False, reason=DENIAL_REASON, sites_tried=40
                ),
            )
        else:
            yield from grant(b, -1, 0)
    yield (
        keys.notice("coord"),
        m.Notice(**env("coord", -1), level="info", text=f"{len(bids) - (late is not None)} permits granted"),
    )

    q_s = {b: 0.0 for b in bids}
    vol = {b: 0.0 for b in bids}
    for k in range(periods):
        season = math.cos(2 * math.pi * k / 52.0)
        yield (
            keys.clock,
            m.Clock(**env("coord", k), period_h=168.0, horizon=horizon, agents=bids, periods_total=periods),
        )
        if late is not None and k == late_from_period - 1:
            yield from grant(late, k, 1)
        built = [b for b in bids if active_from[b] <= k]
        rounds = int(rng.integers(0, max_rounds + 1))
        for r in range(rounds + 1):
            if r > 0:
                yield (
                    keys.round,
                    m.Round(
                        **env("coord", k),
                        round=r,
                        rho=1.0,
                        targets_gj={b: [0.0] * horizon for b in bids},
                        duals_gj={b: [0.0] * horizon for b in bids},
                        primal_residual=1.0 / r,
                        dual_residual=0.5 / r,
                        fix_binaries=(r == rounds),
                    ),
                )
            for b in bids:
                u = (rng.normal(0.0, 30.0, horizon)).round(3).tolist()
                e = [0.01 * x for x in u]
                yield (
                    keys.plan(b),
                    m.Plan(
                        **env(b, k),
                        agent_id=b,
                        round=r,
                        u_m3_per_h=u,
                        energy_in_gj=e,
                        q_s_gj=[q_s[b]] + list(np.cumsum(e) + q_s[b]),
                        demand_gj=[5.0 * season] * horizon,
                        s_h=[int(season > 0)] * horizon,
                        s_n=[int(season <= 0)] * horizon,
                        cost=float(rng.random()),
                        status="optimal",
                        solve_ms=float(rng.uniform(20, 200)),
                    ),
                )
        yield (
            keys.decision,
            m.Decision(
                **env("coord", k),
                rounds_used=rounds,
                accepted_u_m3_per_h={b: 10.0 for b in bids},
                primal_residual=0.01,
                dual_residual=0.02,
                max_planned_disturbance_k=0.3 + 0.1 * season,
                cumulative_net_energy_gj=2.0 * season,
                binding=[
                    m.ConstraintReport(name=f"dT {b}-cold", value=0.2 + 0.05 * i, limit=1.0, unit="K")
                    for i, b in enumerate(bids[:3])
                ],
            ),
        )
        for i, b in enumerate(bids):
            demand = 5.0 * season + 0.5 * i
            has = b in built
            u = 40.0 * season if has else 0.0
            heat = max(demand, 0.0) * 0.8 if has else 0.0
            cold = max(-demand, 0.0) * 0.8 if has else 0.0
            # u > 0 charges: warm injects, cold extracts (and draws its stored temperature)
            wells = (
                [
                    m.WellFlow(
                        well_id=f"{b}-warm",
                        kind="warm",
                        flow_m3_per_h=u,
                        inj_temp_c=16.0,
                        extract_temp_c=None if u >= 0 else 15.0 - 0.1 * k,
                    ),
                    m.WellFlow(
                        well_id=f"{b}-cold",
                        kind="cold",
                        flow_m3_per_h=-u,
                        inj_temp_c=8.0,
                        extract_temp_c=9.0 + 0.1 * k if u > 0 else None,
                    ),
                ]
                if has
                else []
            )
            yield (
                keys.applied(b),
                m.Applied(
                    **env(b, k),
                    agent_id=b,
                    u_m3_per_h=u,
                    wells=wells,
                    demand_gj=demand,
                    delivered_heat_gj=heat,
                    delivered_cold_gj=cold,
                    backup_gj=abs(demand) - heat - cold,
                    electricity_gj=(heat + cold) * 0.25,
                    q_s_gj=q_s[b],
                    s_h=int(season > 0),
                    s_n=int(season <= 0),
                    status="optimal",
                    solve_ms=50.0,
                    ground_energy_gj=0.75 * (heat + cold),
                    doublets=int(has),
                ),
            )
            q_s[b] += 0.01 * u
            vol[b] += abs(u) * 168.0
        wells = []
        for b in built:
            bx, by = pos[b]
            r_th = math.sqrt(4.2 * max(vol[b], 1.0) / (2.8 * math.pi * 20.0))
            wells.append(
                m.WellState(
                    well_id=f"{b}-warm",
                    building_id=b,
                    kind="warm",
                    x_m=bx,
                    y_m=by,
                    temp_c=12.0 + 4.0 * min(1.0, vol[b] / 1e5),
                    flow_m3_per_h=40.0 * season,
                    stored_volume_m3=vol[b],
                    thermal_radius_m=r_th,
                    thermal_radius_field_m=0.9 * r_th,
                    recovery_efficiency=0.7 if k > 1 else None,
                )
            )
            wells.append(
                m.WellState(
                    well_id=f"{b}-cold",
                    building_id=b,
                    kind="cold",
                    x_m=bx + 150.0,
                    y_m=by,
                    temp_c=12.0 - 4.0 * min(1.0, vol[b] / 1e5),
                    flow_m3_per_h=-40.0 * season,
                    stored_volume_m3=vol[b],
                    thermal_radius_m=r_th,
                    thermal_radius_field_m=0.9 * r_th,
                )
            )
        systems = [
            m.SystemState(
                building_id=b, doublets=int(b in built), recovery_efficiency=-0.1 if b in built and k > 1 else None
            )
            for b in bids
        ]
        yield (
            keys.aquifer_state,
            m.AquiferState(
                **env("aquifer", k),
                wells=wells,
                subsurface_use_fraction=min(1.0, 0.01 * (k + 1)),
                energy_balance_error=1e-6,
                ambient_temp_c=12.0,
                step_ms=30.0,
                max_interaction_disturbance_k=0.1,
                systems=systems,
            ),
        )
        if field_every and k % field_every == 0:
            ny, nx = field_shape
            yy, xx = np.mgrid[0:ny, 0:nx]
            field = np.zeros((ny, nx), dtype=np.float32)
            for b in built:
                bx, by = pos[b]
                cx, cy = (bx - x0) / (x1 - x0) * nx, (by - y0) / (y1 - y0) * ny
                field += 5.0 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 4.0)
                cx2 = (bx + 150.0 - x0) / (x1 - x0) * nx
                field -= 5.0 * np.exp(-((xx - cx2) ** 2 + (yy - cy) ** 2) / 4.0)
            yield keys.aquifer_field, m.AquiferField.from_array(field, extent_m, **env("aquifer", k))
    yield keys.run_end, m.RunEnd(**env("coord", periods), periods_completed=periods)


def write_mcap(
    path: Path | str,
    items,
    *,
    chunk_size: int = 16 * 1024,
    finish: bool = True,
    receive_delay_ns: int = 50_000,
    compression: str = "zstd",
    chunked: bool = True,
) -> dict[str, int]:
    """Write ``(key, message)`` items by the recorder's convention; return counts per topic.

    ``finish=False`` leaves the file as a killed recorder would (no summary,
    no footer; the open chunk is still flushed by closing the file, so cut
    the file with :func:`truncate` to lose it). ``compression`` is "zstd",
    "lz4" or "none"; ``chunked=False`` writes the messages unchunked.
    """
    from mcap.writer import CompressionType, Writer

    counts: dict[str, int] = {}
    with open(path, "wb") as f:
        writer = Writer(
            f, chunk_size=chunk_size, compression=CompressionType[compression.upper()], use_chunking=chunked
        )
        writer.start(profile="", library="ates-grid tests")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for key, msg in items:
            if msg.TYPE not in schemas:
                schemas[msg.TYPE] = writer.register_schema(
                    name=msg.TYPE, encoding="jsonschema", data=m.json_schema_bytes(msg.TYPE)
                )
            if key not in channels:
                channels[key] = writer.register_channel(topic=key, message_encoding="json", schema_id=schemas[msg.TYPE])
            seq = counts.get(key, 0)
            writer.add_message(
                channels[key],
                log_time=msg.wall_time_ns + receive_delay_ns,
                data=msg.to_bytes(),
                publish_time=msg.wall_time_ns,
                sequence=seq,
            )
            counts[key] = seq + 1
        if finish:
            writer.finish()
    return counts


def truncate(path: Path | str, keep_fraction: float) -> int:
    """Cut a file to ``keep_fraction`` of its size (a recorder killed mid-write); return the new size."""
    p = Path(path)
    data = p.read_bytes()
    n = int(len(data) * keep_fraction)
    p.write_bytes(data[:n])
    return n


# --------------------------------------------------------------------------- .rrd checks with the rerun CLI


def rerun_cli() -> str:
    """The ``rerun`` executable of this interpreter's environment (else on PATH)."""
    import shutil
    import sys

    beside = Path(sys.executable).parent / "rerun"
    exe = str(beside) if beside.exists() else shutil.which("rerun")
    if exe is None:  # pragma: no cover - rerun-sdk ships it
        raise FileNotFoundError("rerun CLI not found")
    return exe


def _rerun(*args: str, timeout: float = 60.0):
    import os
    import subprocess

    env = dict(os.environ, RERUN_ANALYTICS="0")
    return subprocess.run([rerun_cli(), *args], capture_output=True, text=True, timeout=timeout, env=env)


def rrd_verify(path: Path | str) -> str:
    """``rerun rrd verify PATH``; raises AssertionError with its output unless it passes."""
    out = _rerun("rrd", "verify", str(path))
    text = out.stdout + out.stderr
    assert out.returncode == 0 and "verified without error" in text, text
    return text


def _stats_section(path: Path | str, title: str) -> list[str]:
    out = _rerun("rrd", "stats", str(path))
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    try:
        start = lines.index(title) + 2  # title, dashes
    except ValueError:
        raise AssertionError(f"no {title!r} section in `rerun rrd stats` output:\n{out.stdout[:2000]}") from None
    section = []
    for line in lines[start:]:
        if not line.strip():
            break
        section.append(line.rsplit(":", 1)[0].strip())
    return section


def rrd_entity_paths(path: Path | str, roots: tuple[str, ...] | None = None) -> set[str]:
    """Entity paths ``rerun rrd stats`` lists under the views' roots (blueprint and properties left out)."""
    from grid.viewer.catalogue import ROOTS

    roots = roots or ROOTS
    return {p for p in _stats_section(path, "Num chunks per entity") if p.lstrip("/").split("/")[0] in roots}


def rrd_indexes(path: Path | str) -> set[str]:
    """Timelines ``rerun rrd stats`` lists."""
    return set(_stats_section(path, "Num chunks per index"))


#: A cell holding more values than this is compared by digest (image buffers).
_DIGEST_OVER = 64


def _cell(value):
    if isinstance(value, list) and len(value) > _DIGEST_OVER:
        import hashlib
        import json

        return {"values": len(value), "sha256": hashlib.sha256(json.dumps(value).encode()).hexdigest()}
    return value


def rrd_content(path: Path | str) -> dict[str, dict[str, dict[str, list]]]:
    """What a recording holds, read back from the .rrd with Rerun's own reader (``rerun.chunk.RrdReader``).

    ``{entity: {component: {"type": arrow type, "static": [cell, ...], "temporal": [[[timeline, time], ..., cell], ...]}}}``:
    static cells in the order they were written (the last one is what the
    viewer shows), temporal rows sorted; chunk and row ids, the recording's
    properties (``/__properties``) and the blueprint are left out, so two
    recordings compare equal when they hold the same values at the same
    times on the same entities, however they were cut into chunks.
    """
    import json

    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, dict[str, list]]] = {}
    for chunk in RrdReader(path).stream():
        entity = chunk.entity_path
        if entity.startswith("/__"):
            continue
        batch = chunk.to_record_batch()
        indexes, data = [], []
        for i, f in enumerate(batch.schema):
            kind = (f.metadata or {}).get(b"rerun:kind")
            if kind == b"index":
                col = batch.column(i)
                if pa.types.is_timestamp(col.type):
                    col = col.cast(pa.int64())
                indexes.append((f.name, col.to_pylist()))
            elif kind == b"data":
                data.append((f.metadata[b"rerun:component"].decode(), batch.column(i)))
        indexes.sort()
        for component, column in data:
            rows = out.setdefault(entity, {}).setdefault(
                component, {"type": str(column.type), "static": [], "temporal": []}
            )
            if rows["type"] != str(column.type):
                rows["type"] += f" | {column.type}"
            for r, cell in enumerate(column.to_pylist()):
                if cell is None:  # no value of this component in this row
                    continue
                if indexes:
                    rows["temporal"].append([[name, times[r]] for name, times in indexes] + [_cell(cell)])
                else:
                    rows["static"].append(_cell(cell))
    for components in out.values():
        for rows in components.values():
            rows["temporal"].sort(key=json.dumps)
    return out
