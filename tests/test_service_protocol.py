"""GET /api/protocol and /api/protocol/paired over HTTP (the real app, a real SQLite file, real jobs)."""

from __future__ import annotations

from fastapi.testclient import TestClient

from app.core.config import get_settings
from app.main import create_app
from app.migrate import upgrade
from app.worker.runner import Worker
from liaison import protocol, verdicts
from liaison.catalog import get_preset
from service_utils import small_scenario

API_HEADERS = {"X-Requested-With": "tests"}


def _post(client, seed: int, preset: str = "vesta-j2", alpha: float | None = None) -> int:
    sc = small_scenario(trials=4, seed=seed)
    if preset != "vesta-j2":  # the same shortening on another body: other truths on the same seed
        other = get_preset(preset).model_dump(mode="json")
        other.update(name="small", steps=sc["steps"], trials=4, seed=seed)
        for grid in other["mmae"]["grids"].values():
            grid["count"] = 12
        sc = other
    if alpha is not None:
        sc["ukf"]["alpha"] = alpha
    r = client.post("/api/jobs", json={"scenario": sc})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_thresholds_and_paired_verdicts_over_http(tmp_path):
    settings = get_settings(data_dir=tmp_path / "data", lease_s=5, poll_s=0.05, flush_s=0.05)
    upgrade(settings)
    with TestClient(create_app(settings), headers=API_HEADERS) as c:
        th = c.get("/api/protocol")
        assert th.status_code == 200
        assert th.json() == verdicts.thresholds()
        assert th.json()["nees_window_threshold"] == protocol.NEES_WINDOW_THRESHOLD

        a, b = _post(c, 7), _post(c, 7, alpha=0.01)
        other_seed, other_body = _post(c, 8), _post(c, 7, preset="ceres-j2")
        queued = c.get(f"/api/protocol/paired?a={a}&b={b}")
        assert queued.status_code == 409  # not finished yet
        Worker(settings).run(idle_exit=True)

        got = c.get(f"/api/protocol/paired?a={a}&b={b}")
        assert got.status_code == 200, got.text
        v = got.json()
        ra, rb = (c.get(f"/api/jobs/{j}/results").json() for j in (a, b))
        assert v == {"job_a": a, "job_b": b, **verdicts.paired_verdict(ra, rb)}
        assert v["paired"] and v["seed_a"] == v["seed_b"] == 7 and v["n_a"] == 4
        assert v["both"] + v["neither"] + v["a_only"] + v["b_only"] == 4 and 0 < v["p"] <= 1
        crlb5 = c.get(f"/api/protocol/paired?a={a}&b={b}&criterion=crlb5").json()
        assert crlb5["criterion"] == "crlb5" and crlb5 == {"job_a": a, "job_b": b,
                                                           **verdicts.paired_verdict(ra, rb, "crlb5")}

        seeds = c.get(f"/api/protocol/paired?a={a}&b={other_seed}").json()
        assert not seeds["paired"] and seeds["p"] is None and "different seeds (7 and 8)" in seeds["reason"]
        body = c.get(f"/api/protocol/paired?a={a}&b={other_body}").json()
        assert not body["paired"] and "different truth" in body["reason"]

        assert c.get(f"/api/protocol/paired?a={a}&b=12345").status_code == 404
        assert c.get(f"/api/protocol/paired?a={a}&b={b}&criterion=bogus").status_code == 422
        assert c.get(f"/api/protocol/paired?a={a}").status_code == 422


def test_the_dashboard_keeps_no_copy_of_the_thresholds():
    """protocol.js and compare.js take the protocol's numbers from GET /api/protocol."""
    import re
    from pathlib import Path

    static = Path(__file__).resolve().parent.parent / "frontend" / "static"
    for name in ("protocol.js", "compare.js"):
        code = static.joinpath(name).read_text()
        for value in (protocol.NEES_WINDOW_THRESHOLD, protocol.CRLB_SIGMAS, protocol.CATASTROPHIC_Z,
                      *verdicts.CONSISTENCY_BAND, verdicts.SIGNIFICANCE):
            literal = re.compile(rf"(?<![\w.]){re.escape(f'{value:g}')}(?![\w.])")
            hits = [line for line in code.splitlines() if literal.search(line) and not line.lstrip().startswith("//")]
            assert not [h for h in hits if "≤" in h or ">" in h or "<" in h], (name, value, hits)
    assert 'api("/api/protocol")' in static.joinpath("protocol.js").read_text()
