"""POST /api/bodies/field-sh against the real app (httpx via TestClient, real engine): the
degree-N field maps of the body page, and the 422s that name the field at fault."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.core.config import get_settings
from app.main import create_app
from app.migrate import upgrade
from liaison import gravity, gravity_data
from liaison.fields import field_maps_sh, kaula_field

V20 = gravity_data.VESTA20H
URL = "/api/bodies/field-sh"


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = get_settings(data_dir=tmp_path_factory.mktemp("svc") / "data")
    upgrade(settings)
    with TestClient(create_app(settings)) as c:
        yield c


def test_vesta20h_maps_equal_the_engine(client):
    r = client.post(URL, json={"field": {"kind": "VESTA20H", "degree": 8}, "n": 21, "exaggeration": 10,
                               "split_degree": 3, "plane": "xy", "angle_deg": 30})
    assert r.status_code == 200, r.text
    d = r.json()
    want = field_maps_sh(V20.mu, V20.radius, V20.C, V20.S, plane="xy", n=21, exaggeration=10.0, split_degree=3,
                         angle_deg=30.0)
    assert d["degree"] == 8 and d["mu"] == V20.mu and d["radius"] == V20.radius and "VESTA20H" in d["source"]
    assert [t["key"] for t in d["terms"]] == ["2", "3", "rest"]
    for key in ("g_total", "g_noncentral", "alpha_two_body"):
        assert d[key] == want[key]
    assert d["alpha"] == want["alpha"] and d["spectrum"] == want["spectrum"]


def test_truncated_vesta_and_kaula_and_inline(client):
    d = client.post(URL, json={"field": {"kind": "VESTA20H", "degree": 4}, "n": 11}).json()
    assert d["degree"] == 4 and len(d["spectrum"]["degrees"]) == 4
    k = client.post(URL, json={"field": {"kind": "kaula", "K": 0.01, "degree": 20, "seed": 3}, "n": 11,
                               "radius": 300.0, "mu": 20.0})
    assert k.status_code == 200, k.text
    k = k.json()
    C, S = kaula_field(0.01, 20, 3)
    assert k["kaula_K"] == 0.01 and k["degree"] == 20 and k["radius"] == 300.0 and k["mu"] == 20.0
    assert [t["key"] for t in k["terms"]] == [str(n) for n in range(2, 9)] + ["rest"]
    assert k["spectrum"] == field_maps_sh(20.0, 300.0, C, S, n=11)["spectrum"]
    C, S = gravity.zonal_tesseral_field(J2=0.07, C22=3e-3)
    t = client.post(URL, json={"field": {"kind": "table", "C": C.tolist(), "S": S.tolist(), "radius": 250.0},
                               "n": 11})
    assert t.status_code == 200, t.text
    assert t.json()["radius"] == 250.0 and [x["key"] for x in t.json()["terms"]] == ["2"]


def _fields(r):
    assert r.status_code == 422, r.text
    return [item["field"] for item in r.json()["detail"]]


def test_refusals_name_the_field(client):
    good = np.diag([1.0, 0.0, 0.0]).tolist()
    cases = [
        ({"kind": "table", "C": [[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]], "S": [[0.0, 0.0]] * 3}, "field.C"),  # not square
        ({"kind": "table", "C": good, "S": np.zeros((4, 4)).tolist()}, "field.S"),  # shape differs
        ({"kind": "table", "C": [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 2.0]],
          "S": [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]}, "field.S"),  # S[2][0] must be 0
        ({"kind": "table", "C": [[1.0, 0.3], [0.0, 0.0]], "S": [[0.0, 0.0], [0.0, 0.0]]}, "field.C"),  # above diagonal
        ({"kind": "kaula", "K": 0.01, "degree": 201, "seed": 0}, "field.kaula.degree"),
        ({"kind": "kaula", "K": -1.0, "degree": 8}, "field.kaula.K"),
        ({"kind": "VESTA20H", "degree": 9}, "field.VESTA20H.degree"),
        ({"kind": "table", "C": np.eye(202).tolist(), "S": np.zeros((202, 202)).tolist()}, "field.C"),  # degree 201
        ({"kind": "nope"}, "field"),
    ]
    for spec, field in cases:
        got = _fields(client.post(URL, json={"field": spec, "n": 11}))
        assert any(f == field or f.startswith(field + ".") for f in got), (spec, got)
    # NaN in a table: JSON's NaN literal, refused at its entry
    body = '{"field": {"kind": "table", "C": [[1.0, 0.0], [NaN, 0.0]], "S": [[0.0, 0.0], [0.0, 0.0]]}, "n": 11}'
    got = _fields(client.post(URL, content=body, headers={"Content-Type": "application/json"}))
    assert got == ["field.table.C.1.0"], got
    for extra, field in (({"extent_radii": 1.0}, "extent_radii"), ({"n": 5}, "n"), ({"plane": "ab"}, "plane"),
                         ({"split_degree": 13}, "split_degree"), ({"mu": -1.0}, "mu"), ({"angle_deg": 1e9}, "angle_deg"),
                         ({"bogus": 1}, "bogus")):
        got = _fields(client.post(URL, json={"field": {"kind": "VESTA20H"}, "n": 11, **extra}))
        assert got == [field], (extra, got)
    # the grid budget at a high degree names n
    got = _fields(client.post(URL, json={"field": {"kind": "kaula", "K": 1e-3, "degree": 200}, "n": 151}))
    assert got == ["n"]
    r = client.post(URL, json={"field": {"kind": "kaula", "K": 1e-3, "degree": 200}, "n": 151})
    assert "at most 101 at degree 200" in r.json()["detail"][0]["msg"]


def test_inside_the_body_is_masked_not_refused(client):
    """The grid always reaches inside the body (its centre): those points are null, the rest finite."""
    d = client.post(URL, json={"field": {"kind": "VESTA20H"}, "n": 11, "extent_radii": 1.5}).json()
    ax = np.array(d["axis1"])
    inside = np.hypot(ax[None, :], ax[:, None]) < d["radius"]
    g = d["g_noncentral"]
    assert all((g[j][i] is None) == inside[j, i] for j in range(11) for i in range(11))
    assert all(math.isfinite(v) for row in g for v in row if v is not None)
