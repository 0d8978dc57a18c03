"""Headless Debian chromium for the browser tests and the app benchmark (Playwright).

Never ``playwright install``: we drive the distribution's ``/usr/bin/chromium`` (``.ci/run``
installs it). The flags keep it off the network and on software WebGL (SwiftShader).
"""

from __future__ import annotations

from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]

# An init script for a page (``page.add_init_script``): it counts the triangles each
# WebGL draw call submits, per animation frame, and records in ``window.__almaDraw``:
# ``first``, the page time (ms since navigation start) of the first draw call that brought
# a frame's count to ``threshold``; ``max``, the most any frame drew (a server-side render
# request draws the scene once more within a frame); ``recent``, the last 32 frames'
# counts. With the robot's triangle count as the threshold, ``first`` is the first frame
# that drew the robot: the moment a person sees it, read without a screenshot (a
# screenshot or a server-side render takes seconds under software WebGL).
_DRAW_PROBE = """
(() => {
  const t = {threshold: %d, frames: 0, tris: 0, max: 0, first: null, recent: []};
  window.__almaDraw = t;
  const add = (n) => {
    t.tris += n;
    if (t.first === null && t.tris >= t.threshold) t.first = performance.now();
  };
  for (const C of [window.WebGLRenderingContext, window.WebGL2RenderingContext]) {
    if (!C) continue;
    const p = C.prototype;
    const de = p.drawElements, da = p.drawArrays;
    p.drawElements = function (m, c, ty, o) { add(c / 3); return de.call(this, m, c, ty, o); };
    p.drawArrays = function (m, f, c) { add(c / 3); return da.call(this, m, f, c); };
    const dei = p.drawElementsInstanced, dai = p.drawArraysInstanced;
    if (dei) p.drawElementsInstanced = function (m, c, ty, o, k) {
      add((c / 3) * k); return dei.call(this, m, c, ty, o, k); };
    if (dai) p.drawArraysInstanced = function (m, f, c, k) {
      add((c / 3) * k); return dai.call(this, m, f, c, k); };
  }
  const tick = () => {
    t.max = Math.max(t.max, t.tris);
    t.recent.push(t.tris);
    if (t.recent.length > 32) t.recent.shift();
    t.tris = 0;
    t.frames += 1;
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
})();
"""


def draw_probe(threshold: int) -> str:
    """The page init script that times the first frame drawing ``threshold`` triangles."""
    if threshold < 1:
        raise ValueError(f"threshold must be a positive triangle count, got {threshold}")
    return _DRAW_PROBE % int(threshold)


def robot_probe(viewer) -> str:
    """``draw_probe`` for the first frame that drew ``viewer``'s robot (a ``LabViewer``):
    its ground's triangles and 80 % of its robot's (each drawn once a frame)."""
    return draw_probe(viewer.ground_triangles + int(0.8 * viewer.robot_triangles))


def first_draw_s(page, timeout: float = 60.0) -> float:
    """Seconds from navigation start to the probe's first frame (``draw_probe``), waiting
    up to ``timeout`` s for it. Raises TimeoutError with the most triangles any frame drew."""
    import time

    end = time.monotonic() + timeout
    while True:
        t = page.evaluate("() => window.__almaDraw || null")
        if t is None:
            raise RuntimeError("the page has no draw probe: add_init_script(draw_probe(n))")
        if t["first"] is not None:
            return float(t["first"]) / 1000.0
        if time.monotonic() > end:
            raise TimeoutError(
                f"no frame drew {t['threshold']} triangles in {timeout:.0f} s "
                f"(at most {int(t['max'])} in one of {t['frames']} frames)"
            )
        time.sleep(0.05)
