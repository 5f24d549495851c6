"""The job page coalesces its live step events (real service, real worker, headless Chromium).

A running job sends its job page one SSE ``step`` event per filter step, hundreds a second
and in bursts (the service polls the database every ``sse_poll_s`` and sends what it found as
one chunk). The page records each event's data and draws at most once per animation frame,
with one ``Plotly.extendTraces`` per live plot carrying every pending point
(``frontend/static/job.js``), and gives the plots at most a quarter of the main thread.
These tests check, on a real job, from outside the page's code:

* no point is dropped or reordered: the live Psi(t) and J plots of every trial they showed
  end with exactly the points of that trial's step events, as the database holds them, and
  as many as the step events the page received (counted on ``EventSource``); a page behind
  the stream passes over a trial that ended before its turn (it says how many), never the last;
* the page draws far fewer times than it receives events: the live progress bar is replaced
  (a mutation of ``#step-bar``, seen by a ``MutationObserver``) once per render, not once per
  event;
* the main thread stays responsive while the events stream: animation frames keep coming
  (a ``requestAnimationFrame`` heartbeat) and long tasks (``PerformanceObserver``,
  ``longtask``) take under half of the time;
* without animation frames (a hidden tab) the fallback timer renders, and no point is lost.

Each check on renders and responsiveness fails with the page as it was before (one render per
event): measured in the comments below.
"""

from __future__ import annotations

import json
import sqlite3
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dashboard_utils import browser_fixture, Guard, Service, require_browser, wait_page_following_job  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.timeout(400)]

playwright_sync = require_browser()

VIEWPORT = {"width": 1366, "height": 768}
WORKER_READY_S = 900.0  # seconds: a first worker compiles the engine's kernels (numba's cache)

# What the page receives and does, recorded from outside its code (installed before it runs):
# step events counted per trial as EventSource dispatches them; each live plot's points copied
# when the page replaces the plot (Plotly.react) or removes the live section; replacements of
# the live progress bar; the animation-frame heartbeat and the long tasks while steps stream.
PROBE = r"""(() => {
  const P = window.__probe = {steps: {}, stepEvents: 0, firstStepAt: null, lastStepAt: null,
    snapshots: [], extends: {}, stepBarWrites: 0, frames: [], longTasks: []};
  const now = () => performance.now();
  const add = EventSource.prototype.addEventListener;
  EventSource.prototype.addEventListener = function (type, fn, ...rest) {
    if (type === 'step') {
      const inner = fn;
      fn = function (ev) {
        const d = JSON.parse(ev.data);
        P.steps[d.trial] = (P.steps[d.trial] || 0) + 1; P.stepEvents++;
        P.lastStepAt = now(); if (P.firstStepAt === null) { P.firstStepAt = P.lastStepAt; observe(); }
        return inner.call(this, ev);
      };
    }
    return add.call(this, type, fn, ...rest);
  };
  const copy = (gd, i) => Array.from((gd && gd.data && gd.data[i] && gd.data[i].x) || []);
  const snapshot = (why, root = document) => {
    const psi = root.querySelector('#plot-live-psi'), J = root.querySelector('#plot-live-J2');
    if (!psi || !psi.data) return;
    const m = /trial (\d+)/.exec((psi.layout && psi.layout.title && psi.layout.title.text) || '');
    if (m) P.snapshots.push({why, trial: Number(m[1]), x: copy(psi, 0), y: Array.from(psi.data[0].y),
                             jx: copy(J, 2), jy: Array.from((J && J.data && J.data[2].y) || [])});
  };
  let plotly;
  Object.defineProperty(window, 'Plotly', {configurable: true, get: () => plotly, set: (p) => {
    const react = p.react, extend = p.extendTraces;
    p.react = function (gd, ...rest) {
      if (gd && gd.id === 'plot-live-psi') snapshot('react');
      return react.call(this, gd, ...rest);
    };
    p.extendTraces = function (gd, ...rest) {
      const id = (typeof gd === 'string' ? gd : gd && gd.id) || '?';
      P.extends[id] = (P.extends[id] || 0) + 1;
      return extend.call(this, gd, ...rest);
    };
    plotly = p;
  }});
  const observe = () => {   // at the first step event: the page has built its skeleton by then
    new MutationObserver((rs) => { if (document.getElementById('live')) P.stepBarWrites += rs.length; })
      .observe(document.getElementById('step-bar'), {childList: true});
    new MutationObserver((rs) => {
      for (const r of rs) for (const n of r.removedNodes) if (n.id === 'live') snapshot('removed', n);
    }).observe(document.getElementById('main'), {childList: true});
  };
  const beat = (t) => { if (P.firstStepAt !== null) P.frames.push(t); requestAnimationFrame(beat); };
  requestAnimationFrame(beat);
  try {
    new PerformanceObserver((list) => {
      for (const e of list.getEntries()) P.longTasks.push([e.startTime, e.duration]);
    }).observe({type: 'longtask', buffered: true});
  } catch { /* no longtask timing in this browser: the heartbeat still measures */ }
})();"""

# Read once the stream is over: the heartbeat's gaps and the long tasks inside the stream's window.
MEASURE = r"""() => {
  const P = window.__probe, a = P.firstStepAt, b = P.lastStepAt;
  const f = P.frames.filter((t) => t >= a && t <= b + 100);
  let maxGap = 0; for (let i = 1; i < f.length; i++) maxGap = Math.max(maxGap, f[i] - f[i - 1]);
  const lt = P.longTasks.filter(([s, d]) => s + d >= a && s <= b);
  return {stream_ms: b - a, frames: f.length, max_frame_gap_ms: maxGap,
          long_tasks: lt.length, long_task_ms: lt.reduce((s, [, d]) => s + d, 0),
          longest_task_ms: lt.reduce((m, [, d]) => Math.max(m, d), 0),
          step_events: P.stepEvents, steps: P.steps, step_bar_writes: P.stepBarWrites, extends: P.extends,
          page: window.liaisonLive || null};
}"""


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    """The service, with its worker ready: a first short job has run (a fresh checkout's first
    worker compiles the engine's kernels, minutes on a loaded machine), so a job submitted next
    starts at once and its page, opened at once, sees it run."""
    svc = Service(tmp_path_factory.mktemp("coalescing") / "data").start()
    warm = svc.request("POST", "/api/jobs", {"scenario": bank_only(svc, steps=10, count=12), "trials": 1, "seed": 1})
    assert svc.wait_job(warm["id"], timeout=WORKER_READY_S)["status"] == "succeeded"
    yield svc
    svc.stop()


browser = browser_fixture()


@pytest.fixture
def page(browser):
    ctx = browser.new_context(viewport=VIEWPORT)
    pg = ctx.new_page()
    pg.set_default_timeout(30_000)
    guard = Guard(pg)
    yield pg
    ctx.close()
    guard.check()


def bank_only(service, *, steps: int, count: int) -> dict:
    """vesta-j2 with ``steps`` steps and ``count`` hypotheses, the bank run to the end (no
    hand-over, no smoother), so every step streams a Psi value, hundreds of steps a second."""
    s = service.get("/api/presets/vesta-j2")
    s["steps"] = steps
    s["mmae"]["grids"]["J2"]["count"] = count
    s["estimator"].update(handover="none", smoother=False)
    return s


def stored_steps(service, job_id) -> dict[int, list[dict]]:
    """Every step event of the job in the database, per trial, in the order it was stored."""
    con = sqlite3.connect(f"file:{service.data_dir / 'liaison.sqlite'}?mode=ro", uri=True, timeout=30)
    try:
        rows = con.execute("SELECT trial_index, data FROM event WHERE job_id = ? AND type = 'step' ORDER BY id",
                           (job_id,)).fetchall()
    finally:
        con.close()
    out: dict[int, list[dict]] = {}
    for trial, data in rows:
        out.setdefault(trial, []).append(json.loads(data))
    return out


def run_and_watch(page, service, *, trials: int, steps: int, count: int, seed: int) -> tuple[dict, dict]:
    """Submit a job, open its page at once (the stream replays the steps from t0), wait for its
    results; the probe's measures and the job."""
    page.add_init_script(PROBE)
    job = service.request("POST", "/api/jobs", {"scenario": bank_only(service, steps=steps, count=count),
                                                 "trials": trials, "seed": seed})
    page.goto(service.base + job["dashboard_url"])
    wait_page_following_job(page, "!!document.getElementById('convergence-table')", service, job["id"],
                            live=False, what="the convergence table")
    return page.evaluate(MEASURE), job


def test_every_step_point_reaches_the_live_plots_and_renders_are_few(page, service):
    trials, steps = 3, 1000   # trials of seconds each: the plots change trial while the page keeps up
    m, job = run_and_watch(page, service, trials=trials, steps=steps, count=200, seed=21)
    print("\ncoalescing:", json.dumps({k: v for k, v in m.items() if k != "steps"}))
    stored = stored_steps(service, job["id"])
    assert sorted(stored) == list(range(trials)) and all(len(v) == steps for v in stored.values())
    # (a) every point, in order: each trial the plots showed, as they were when the page replaced
    # them (or removed them at the end); a page behind the stream may pass over a trial that
    # ended before its turn, never the last
    snaps = {s["trial"]: s for s in page.evaluate("window.__probe.snapshots")}
    assert trials - 1 in snaps and len(snaps) >= 2, sorted(snaps)
    assert m["page"]["passedOver"] == trials - len(snaps), (m["page"], sorted(snaps))
    for trial, s in snaps.items():
        events = stored[trial]
        assert m["steps"][str(trial)] == len(events), (trial, m["steps"])
        assert len(s["x"]) == len(s["jx"]) == len(events), (trial, len(s["x"]), len(s["jx"]), len(events))
        assert s["x"] == pytest.approx([e["t"] / 3600 for e in events], rel=1e-15, abs=0), trial
        assert s["y"] == pytest.approx([e["psi"] for e in events], rel=1e-15, abs=0), trial
        assert s["jy"] == pytest.approx([e["J"][0] for e in events], rel=1e-15, abs=0), trial
    # (b) far fewer renders than events: the progress bar is replaced once per render
    events = m["step_events"]
    assert events == trials * steps == sum(m["steps"].values()) == m["page"]["stepEvents"], m
    assert m["page"]["renders"] * 10 <= events, m
    assert m["step_bar_writes"] * 10 <= events, m
    assert m["extends"].get("plot-live-psi", 0) * 10 <= events, m
    # (c) responsive while the steps stream: animation frames kept coming (20 a second at
    # least, of 60), and under half of the time went to long tasks (shares of the stream's own
    # length, which a slower machine stretches as it stretches the page's work). This job on
    # this machine (2 cores, loaded), the page as it was (one render per event): 257 frames in
    # 27.0 s (9.5 a second), 80 % of it in long tasks, the longest 2.5 s, and 3,000 progress-bar
    # replacements; coalesced, in 3 runs: 43-45 frames a second, 24-26 % in long tasks, the
    # longest 0.26-0.48 s (one Plotly redraw), 78-102 replacements.
    seconds = m["stream_ms"] / 1000
    assert seconds > 1 and m["frames"] >= 20 * seconds, m
    assert m["long_task_ms"] <= 0.5 * m["stream_ms"], m


# A hidden tab gets no animation frames: the page renders by its fallback timer, and the plots
# still end with every point. The frames stop once the page has loaded (without any, Chromium
# took 14 s to load it here).
NO_FRAMES = """document.addEventListener('DOMContentLoaded', () => {
  window.requestAnimationFrame = () => 0; window.cancelAnimationFrame = () => {};
});"""


def test_without_animation_frames_the_fallback_timer_draws_every_point(page, service):
    trials, steps = 2, 1000   # the page loads within the first trial
    page.add_init_script(NO_FRAMES)
    m, job = run_and_watch(page, service, trials=trials, steps=steps, count=200, seed=22)
    print("\nno frames:", json.dumps({k: v for k, v in m.items() if k != "steps"}))
    assert m["frames"] == 0 and m["step_events"] == trials * steps, m  # no heartbeat either
    stored = stored_steps(service, job["id"])
    snaps = {s["trial"]: s for s in page.evaluate("window.__probe.snapshots")}
    assert trials - 1 in snaps, sorted(snaps)
    for trial, s in snaps.items():
        assert s["x"] == pytest.approx([e["t"] / 3600 for e in stored[trial]], rel=1e-15, abs=0), trial
        assert len(s["jx"]) == len(stored[trial]), trial
    assert 0 < m["step_bar_writes"] * 10 <= m["step_events"] == trials * steps, m
