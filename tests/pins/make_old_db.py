"""Make the service database of ``tests/pins/old_service/`` with the code of commit c9692e6.

    git archive c9692e6 app liaison migrations frontend alembic.ini tests/service_utils.py \
        tests/conftest.py | tar -x -C OLD_TREE
    cd OLD_TREE && python /path/to/tests/pins/make_old_db.py OUT_DIR

It runs that commit's own ``liaison serve`` (from OLD_TREE, the current directory) and stores,
through its HTTP API, the scenario of the service tests' short runs (vesta-j2, 10 steps, 12
grid values) in the old shape of the settings; job 1 runs it to ``succeeded`` (2 trials,
seed 7); job 2, the same scenario by its id, is left ``queued`` (the server then runs no
worker). ``tests/test_upgrade.py`` starts today's server on a copy of it.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path.cwd() / "tests"))
from service_utils import running_server, small_scenario, wait_for  # noqa: E402  (the old tree's)


def main(out: Path) -> int:
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    scenario = small_scenario(name="old-shape", steps=10, count=12, trials=2, seed=7)
    assert "split_passes" in scenario["estimator"]["handover"], "run this from the old tree"
    with running_server(out, workers=1) as server, server.client() as c:
        sid = c.post("/api/scenarios", json=scenario).raise_for_status().json()["id"]
        job = c.post("/api/jobs", json={"scenario_id": sid}).raise_for_status().json()["id"]
        wait_for(lambda: c.get(f"/api/jobs/{job}").json()["status"] == "succeeded", timeout=300, what="job 1")
    with running_server(out, workers=0) as server, server.client() as c:
        queued = c.post("/api/jobs", json={"scenario_id": sid}).raise_for_status().json()
        assert queued["status"] == "queued", queued
    print(f"scenario {sid}, job {job} succeeded, job {queued['id']} queued, in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]).resolve()))
