"""The HTTP half of .ci/docker_e2e.sh, with the standard library only (runs on the host's python3).

    python3 .ci/docker_e2e_http.py health URL [--expect ok|degraded] [--naming TEXT] [--dask-ok]
    python3 .ci/docker_e2e_http.py job URL [--trials N] [--timeout S] [--out FILE]

``health`` waits (bounded) for /api/health to answer and checks its status; ``job`` submits
a vesta-j2 job, follows it to ``succeeded`` (printing each change of state), and fetches
its results.nc, which must be a NetCDF file. Exits non-zero with the reason on failure.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import urllib.error
import urllib.request

POLL_S = 1.0  # seconds between polls


def get(url: str, timeout: float = 15.0) -> bytes:
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return r.read()


def post_json(url: str, body: dict) -> dict:
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return json.loads(r.read())
    except urllib.error.HTTPError as exc:
        sys.exit(f"POST {url} answered {exc.code}: {exc.read()[:2000].decode(errors='replace')}")


def say(msg: str) -> None:
    print(f"[docker-e2e-http {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def health(args) -> int:
    deadline, last = time.monotonic() + args.timeout, None
    while time.monotonic() < deadline:
        try:
            t0 = time.monotonic()
            h = json.loads(get(args.url + "/api/health"))
            elapsed = time.monotonic() - t0
            break
        except (urllib.error.URLError, OSError, ValueError) as exc:
            last = exc
            time.sleep(POLL_S)
    else:
        sys.exit(f"/api/health did not answer within {args.timeout:.0f} s ({last})")
    say(f"/api/health in {elapsed:.1f} s: status {h['status']}, problems {h.get('problems')}, dask {h.get('dask')}")
    if h["status"] != args.expect:
        sys.exit(f"expected health {args.expect}, got {json.dumps(h)}")
    if args.naming and not any(args.naming in p for p in h.get("problems", [])):
        sys.exit(f"no problem in /api/health names {args.naming!r}: {json.dumps(h)}")
    if args.dask_ok and not (h.get("dask") or {}).get("ok"):
        sys.exit(f"/api/health does not report a reachable Dask scheduler: {json.dumps(h)}")
    return 0


def job(args) -> int:
    t0 = time.monotonic()
    jid = post_json(args.url + "/api/jobs", {"preset": "vesta-j2", "trials": args.trials, "seed": 5})["id"]
    say(f"job {jid} submitted ({args.trials} trials of vesta-j2)")
    seen, deadline = None, time.monotonic() + args.timeout
    while time.monotonic() < deadline:
        j = json.loads(get(f"{args.url}/api/jobs/{jid}"))
        done = j["progress"]["trials_done"]
        state = (j["status"], done)
        if state != seen:
            say(f"job {jid}: {j['status']} ({done}/{j['progress']['trials_total']} trials) "
                f"at {time.monotonic() - t0:.0f} s")
            seen = state
        if j["status"] == "succeeded":
            break
        if j["status"] in ("failed", "cancelled"):
            sys.exit(f"job {jid} ended {j['status']}: {json.dumps(j)[:2000]}")
        time.sleep(POLL_S)
    else:
        sys.exit(f"job {jid} not succeeded within {args.timeout:.0f} s (last: {seen})")
    nc = get(f"{args.url}/api/jobs/{jid}/results.nc", timeout=60)
    if nc[:3] != b"CDF":
        sys.exit(f"results.nc of job {jid} is not NetCDF: {nc[:80]!r}")
    if args.out:
        with open(args.out, "wb") as f:
            f.write(nc)
    say(f"job {jid} succeeded in {time.monotonic() - t0:.0f} s; results.nc {len(nc)} bytes (NetCDF)")
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    h = sub.add_parser("health")
    h.add_argument("url")
    h.add_argument("--expect", default="ok", choices=["ok", "degraded"])
    h.add_argument("--naming", default=None, help="a text one of the problems must contain")
    h.add_argument("--dask-ok", action="store_true", help="the Dask scheduler must be reported reachable")
    h.add_argument("--timeout", type=float, default=60.0)
    j = sub.add_parser("job")
    j.add_argument("url")
    j.add_argument("--trials", type=int, default=2)
    j.add_argument("--timeout", type=float, default=300.0)
    j.add_argument("--out", default=None)
    args = p.parse_args()
    return health(args) if args.cmd == "health" else job(args)


if __name__ == "__main__":
    sys.exit(main())
