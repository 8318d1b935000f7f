"""InteractionReply on the wire: G sparse (rows, cols, g_k_per_gj), validated by the schema."""

from __future__ import annotations

import io
import json
import pickle

import numpy as np
import pytest

from aquifer.interaction import interaction_matrix
from aquifer.model import Well, box_aquifer
from grid import physics
from grid.errors import MessageError
from grid.protocol import messages as m

ENV = dict(sender="aquifer", run_id="r1", period=-1, sim_time_h=0.0)
#: the reach of the lattice's coefficients, in thermal radii (city-100 uses the same)
REACH_FACTOR = 6.0


def _lattice(n_side: int) -> tuple[list[Well], object, float]:
    """n_side² doublets on a square lattice (3.5 R_th apart), the cold well half a pitch off the warm one."""
    spec = box_aquifer(2000.0, 20.0)
    r = physics.thermal_radius_m(
        100_000.0,
        spec.grid.thickness_m,
        spec.properties.aquifer_heat_capacity_j_per_m3_k,
        spec.properties.water_heat_capacity_j_per_m3_k,
    )
    pitch = 3.5 * r
    wells: list[Well] = []
    for a in range(n_side):
        for b in range(n_side):
            k, x, y = len(wells) // 2, 100.0 + a * pitch, 100.0 + b * pitch
            wells += [
                Well(f"w{k}", f"b{k}", x, y, kind="warm"),
                Well(f"c{k}", f"b{k}", x + 0.5 * pitch, y + 0.5 * pitch, kind="cold"),
            ]
    return wells, spec, r


@pytest.fixture(scope="module")
def lattice_200():
    """200 wells and their G computed by the aquifer within the reach (zeros beyond it)."""
    wells, spec, r = _lattice(10)
    ids, g = interaction_matrix(spec, wells, reach_m=REACH_FACTOR * r)
    return wells, list(ids), np.asarray(g, dtype=float)


def _reply(wells: list[Well], ids: list[str], g) -> m.InteractionReply:
    by_id = {w.well_id: w for w in wells}
    return m.InteractionReply.from_matrix(
        g,
        well_ids=ids,
        building_ids=[by_id[i].building_id for i in ids],
        kinds=[by_id[i].kind for i in ids],
        **ENV,
    )


def _dense_v1(rep: m.InteractionReply) -> bytes:
    """The reply as schema version 1 wrote it: G dense, no rows / cols."""
    d = json.loads(rep.to_bytes())
    for name in ("rows", "cols"):
        del d[name]
    d["schema_version"] = 1
    d["g_k_per_gj"] = rep.g_dense_k_per_gj().tolist()
    return json.dumps(d, separators=(",", ":")).encode()


def test_the_sparse_reply_round_trips_to_exactly_the_g_the_aquifer_computed(lattice_200):
    wells, ids, g = lattice_200
    nnz = np.count_nonzero(g)
    assert 0 < nnz < g.size  # coefficients within the reach, exact zeros beyond
    rep = _reply(wells, ids, g)
    assert len(rep.g_k_per_gj) == nnz == len(rep.rows) == len(rep.cols)
    back = m.decode(rep.to_bytes(), expected=m.InteractionReply)
    assert isinstance(back, m.InteractionReply)
    assert back.schema_version == m.SCHEMA_VERSION
    assert np.array_equal(back.g_dense_k_per_gj(), g)  # exactly, zeros included
    assert np.array_equal(back.g_sparse_k_per_gj().toarray(), g)
    assert back.g_sparse_k_per_gj().nnz == nnz
    # from a scipy.sparse matrix: the same message
    import scipy.sparse as sps

    assert _reply(wells, ids, sps.csr_matrix(g)).g_k_per_gj == rep.g_k_per_gj


def test_the_sparse_form_is_smaller_than_the_dense_one_on_a_200_well_lattice(lattice_200):
    wells, ids, g = lattice_200
    rep = _reply(wells, ids, g)
    sparse_b, dense_b = len(rep.to_bytes()), len(_dense_v1(rep))
    empty_b = len(_reply(wells, ids, np.zeros_like(g)).to_bytes())  # envelope and ids, no coefficient
    w, nnz = len(ids), np.count_nonzero(g)
    density = nnz / (w * w)
    ratio = sparse_b / dense_b
    # a nonzero costs the sparse form at most ~8 times what the dense form spends on any entry
    # (two indices and the value vs at least "0.0,"): the ratio is bounded by the density
    assert ratio < 1.0
    assert ratio <= empty_b / dense_b + 8.0 * density, (sparse_b, dense_b, density)
    assert sparse_b - empty_b <= nnz * (2 * (len(str(w)) + 1) + 26)


def test_the_dense_form_of_schema_version_1_still_decodes(lattice_200):
    wells, ids, g = lattice_200
    old = m.decode(_dense_v1(_reply(wells, ids, g)))
    assert isinstance(old, m.InteractionReply)
    assert old.schema_version == 1
    assert np.array_equal(old.g_dense_k_per_gj(), g)
    assert len(old.g_k_per_gj) == np.count_nonzero(g)  # converted to the nonzeros


def _three() -> dict:
    rep = m.InteractionReply.from_matrix(
        np.array([[2e-3, 0.0, -1e-4], [0.0, 2e-3, 0.0], [-1e-4, 0.0, 2e-3]]),
        well_ids=["a-warm", "a-cold", "b-cold"],
        building_ids=["a", "a", "b"],
        kinds=["warm", "cold", "cold"],
        **ENV,
    )
    return json.loads(rep.to_bytes())


@pytest.mark.parametrize(
    ("change", "field", "why"),
    [
        (dict(rows=[0, 1, 2, 0]), "g_k_per_gj", "equal lengths"),
        (dict(g_k_per_gj=[2e-3]), "g_k_per_gj", "equal lengths"),
        (dict(rows=[0, 1, 2, 3, 2], cols=[0, 1, 2, 0, 3]), "rows", "outside the 3 well_ids"),
        (dict(cols=[0, 1, 5, 0, 2]), "cols", "outside the 3 well_ids"),
        (dict(cols=[0, -1, 2, 0, 2]), "cols", "greater than or equal to 0"),
        (dict(rows=[0, 0, 1, 2, 2], cols=[0, 0, 1, 0, 2]), "g_k_per_gj", "listed more than once"),
        (dict(g_k_per_gj=[2e-3, "NaN", 2e-3, -1e-4, 2e-3]), "g_k_per_gj", "finite"),
        (dict(g_k_per_gj=[2e-3, "Infinity", 2e-3, -1e-4, 2e-3]), "g_k_per_gj", "finite"),
    ],
)
def test_a_malformed_reply_is_rejected_naming_the_field(change, field, why):
    d = _three()
    assert len(d["rows"]) == 5
    d.update(change)
    payload = json.dumps(d).replace('"NaN"', "NaN").replace('"Infinity"', "Infinity")
    with pytest.raises(MessageError, match=rf"InteractionReply\.{field}\b.*{why}"):
        m.decode(payload, expected=m.InteractionReply)


@pytest.mark.parametrize(
    ("dense", "why"),
    [
        ([[1.0, 0.0], [0.0, 1.0]], "not 3 x 3"),
        ([[1.0, 0.0, 0.0], [0.0, 1.0], [0.0, 0.0, 1.0]], "not 3 x 3"),
        ([[1.0, 0.0, 0.0], [0.0, "x", 0.0], [0.0, 0.0, 1.0]], "not a number"),
        ([[1.0, 0.0, 0.0], [0.0, None, 0.0], [0.0, 0.0, 1.0]], "not a number"),
        ([[1.0, 0.0, 0.0], [0.0, "NaN", 0.0], [0.0, 0.0, 1.0]], "finite"),
    ],
)
def test_a_malformed_dense_reply_is_rejected_naming_the_field(dense, why):
    d = _three()
    del d["rows"], d["cols"]
    d.update(schema_version=1, g_k_per_gj=dense)
    with pytest.raises(MessageError, match=rf"g_k_per_gj\b.*{why}"):
        m.decode(json.dumps(d).replace('"NaN"', "NaN"), expected=m.InteractionReply)


def test_a_dense_matrix_with_coordinates_is_rejected():
    d = _three()
    d["g_k_per_gj"] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    with pytest.raises(MessageError, match="g_k_per_gj: a dense matrix"):
        m.decode(json.dumps(d))


def test_from_matrix_refuses_a_matrix_of_another_shape_or_non_finite():
    ids = dict(well_ids=["a", "b"], building_ids=["a", "b"], kinds=["warm", "cold"])
    with pytest.raises(MessageError, match="g_k_per_gj: shape"):
        m.InteractionReply.from_matrix(np.zeros((2, 3)), **ids, **ENV)
    with pytest.raises(MessageError, match="g_k_per_gj: NaN"):
        m.InteractionReply.from_matrix(np.array([[np.nan, 0.0], [0.0, 1.0]]), **ids, **ENV)
    empty = m.InteractionReply.from_matrix(np.zeros((0, 0)), well_ids=[], building_ids=[], kinds=[], **ENV)
    assert empty.g_dense_k_per_gj().shape == (0, 0) and empty.g_k_per_gj == []


def test_the_aquifer_service_sends_the_sparse_form_of_its_g(tmp_path):
    from aquifer.checkpoint import ModelPickler
    from aquifer.service import AquiferService
    from grid.protocol.scenario import load_scenario
    from grid.runtime.bus import InProcessHub

    sc = load_scenario("smoke")
    svc = AquiferService(InProcessHub().session("aquifer"), sc, "t", checkpoint=tmp_path / "aquifer.ckpt")
    rep = svc.interaction()
    raw = json.loads(rep.to_bytes())
    assert {"rows", "cols"} <= set(raw) and all(not isinstance(v, list) for v in raw["g_k_per_gj"])
    ids, g = interaction_matrix(svc.model.spec, list(svc.model.wells), backend=sc.aquifer.backend)
    back = m.decode(rep.to_bytes(), expected=m.InteractionReply)
    assert isinstance(back, m.InteractionReply)
    assert list(back.well_ids) == list(ids)
    assert np.array_equal(back.g_dense_k_per_gj(), np.asarray(g, dtype=float))

    # a checkpoint written before schema version 2 holds the reply with G dense: resumed, it is sparse
    svc.save_checkpoint()
    head, model, state = pickle.loads((tmp_path / "aquifer.ckpt").read_bytes())
    d = {k: v for k, v in rep.__dict__.items() if k not in ("rows", "cols")}
    old = m.InteractionReply.model_construct(**{**d, "schema_version": 1, "g_k_per_gj": g.tolist()})
    for name in ("rows", "cols"):  # not fields of version 1
        old.__dict__.pop(name)
    state["interaction"] = old
    buf = io.BytesIO()
    ModelPickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump((head, model, state))
    (tmp_path / "aquifer.ckpt").write_bytes(buf.getvalue())
    resumed = AquiferService(InProcessHub().session("aquifer"), sc, "t", checkpoint=tmp_path / "aquifer.ckpt")
    again = resumed.interaction()
    assert again.schema_version == m.SCHEMA_VERSION
    assert again.rows == rep.rows and again.cols == rep.cols and again.g_k_per_gj == rep.g_k_per_gj
