"""The lab end to end in a real browser: Debian's chromium driven by Playwright.

One ``LabViewer`` (its ``loop()`` in a daemon thread) serves a free localhost port; one
headless chromium page loads it, and the tests below run in file order on that page:
first rendered frame, camera set from the server, a drag of the end-effector gizmo that
must move the MPC target server-side, policy and arm switches through the dropdowns, and a
~3 s recording through the Record tab that is read back. A screenshot for humans lands in
``tests/artifacts/`` (git-ignored).

Recipe: never ``playwright install``; chromium comes from apt
(``.ci/run`` installs it). Without it the tests skip, except under CI (``CI`` set), where
a missing browser is a failure. With software WebGL on a busy 2-core machine the page draws
2-4 frames/s, so every real click takes 1-3 s: timeouts here are generous on purpose.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lab.app.browser import CHROMIUM, CHROMIUM_ARGS, first_draw_s, robot_probe
from lab.learning.manifest import SNAPSHOTS_GROUP, snapshot_name

pytestmark = pytest.mark.slow

VIEWPORT = {"width": 1024, "height": 640}
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
TINY = snapshot_name("tiny")  # in the menu: SNAPSHOTS_GROUP, run "tiny"


def require_browser() -> None:
    """Skip (outside CI) or fail (CI set) with the reason when the browser is missing."""
    problem = None
    if not CHROMIUM.is_file():
        problem = f"{CHROMIUM} not found: `apt-get install chromium` (Debian's; .ci/run does it)"
    else:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError as e:
            problem = f"playwright is not installed ({e}): pip install -e '.[test]'"
    if problem is None:
        return
    if os.environ.get("CI"):
        pytest.fail(f"CI needs the browser tests: {problem}", pytrace=False)
    pytest.skip(problem)


def wait_for(cond: Callable[[], object], timeout: float = 30.0, what: str = "") -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def render_until(client, cond: Callable[[np.ndarray], bool], what: str,
                 timeout: float = 60.0) -> np.ndarray:  # fmt: skip
    """The first 640 x 480 render of ``client`` (int RGB) that meets ``cond``."""
    end = time.monotonic() + timeout
    while True:
        img = client.get_render(480, 640, timeout=60).astype(int)
        if cond(img):
            return img
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def changed_pixels(a: np.ndarray, b: np.ndarray) -> int:
    """Pixels whose colour differs by more than 60 (sum over RGB) between two renders."""
    return int((np.abs(a - b).sum(axis=-1) > 60).sum())


def settled_render(client, what: str = "the view to settle") -> np.ndarray:
    """A render equal to the one before it: the page has drawn what it was sent (a paused
    or still scene)."""
    last: list[np.ndarray] = []

    def same(img: np.ndarray) -> bool:
        ok = bool(last) and changed_pixels(img, last[-1]) == 0
        last.append(img)
        return ok

    return render_until(client, same, what)


def camera_at(client, position, look_at) -> None:
    """Move the page's camera and wait until the page reports it there."""
    client.camera.position = tuple(position)
    client.camera.look_at = tuple(look_at)

    wait_for(lambda: np.allclose(client.camera.position, position, atol=1e-3), 30,
             "the camera move")  # fmt: skip


def project_to_css(
    p_w: np.ndarray,
    cam_w: np.ndarray,
    look_at_w: np.ndarray,
    up_w: np.ndarray,
    fov_y: float,
    box: dict[str, float],
) -> tuple[float, float]:
    """CSS pixel of world point ``p_w`` on a canvas with bounding ``box`` (x, y, width,
    height) seen by a pinhole camera at ``cam_w`` looking at ``look_at_w``: with the camera
    axes (right r, up u, forward f) and d = p - cam, x_ndc = (d.r) / ((d.f) tan(fov/2)
    aspect), y_ndc = (d.u) / ((d.f) tan(fov/2)), aspect = width / height."""
    f = look_at_w - cam_w
    f = f / np.linalg.norm(f)
    r = np.cross(f, up_w)
    r = r / np.linalg.norm(r)
    u = np.cross(r, f)
    d = p_w - cam_w
    t = np.tan(fov_y / 2.0)
    x_ndc = (d @ r) / ((d @ f) * t * box["width"] / box["height"])
    y_ndc = (d @ u) / ((d @ f) * t)
    return (
        box["x"] + (x_ndc + 1.0) / 2.0 * box["width"],
        box["y"] + (1.0 - y_ndc) / 2.0 * box["height"],
    )


@dataclass
class Lab:
    viewer: Any  # lab.app.viewer.LabViewer
    thread: threading.Thread
    page: Any  # playwright Page
    client: Any  # viser ClientHandle of the page
    policy_root: Path
    first_frame_s: float  # page.goto to the first server-side render back
    robot_drawn_s: float  # navigation start to the first frame that drew the robot


@pytest.fixture(scope="module")
def lab(tmp_path_factory) -> Iterator[Lab]:
    require_browser()
    from playwright.sync_api import expect, sync_playwright
    from test_app import make_tiny_policy

    import lab.deploy.sim as sim_module
    from lab.app.viewer import LabViewer, ViewerConfig
    from lab.learning.manifest import available_policies
    from lab.recording.reconstruct import free_port

    root = tmp_path_factory.mktemp("policies")
    make_tiny_policy(root)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sim_module, "available_policies", lambda: available_policies(root))
        port = free_port()
        viewer = LabViewer(ViewerConfig(host="127.0.0.1", port=port, policy="stand"))
        thread = threading.Thread(target=viewer.loop, daemon=True, name="lab-loop")
        thread.start()
        pw = sync_playwright().start()
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
        )
        try:
            page = browser.new_page(viewport=VIEWPORT)  # type: ignore[arg-type]
            page.set_default_timeout(60_000)
            # a server-side change reaches the page in well under a second on an idle host
            # but took over 5 s (Playwright's default for ``expect``) on a loaded CI host
            expect.set_options(timeout=60_000)
            page.add_init_script(robot_probe(viewer))
            t0 = time.monotonic()
            page.goto(f"http://127.0.0.1:{port}")
            robot_drawn_s = first_draw_s(page, timeout=90)
            page.wait_for_selector("canvas")
            page.get_by_role("button", name="Reset", exact=True).wait_for()
            wait_for(lambda: len(viewer.server.get_clients()) == 1, 30, "the page's websocket")
            client = next(iter(viewer.server.get_clients().values()))
            client.get_render(240, 320, timeout=90)  # blocks until the browser drew a frame
            yield Lab(viewer, thread, page, client, root, time.monotonic() - t0, robot_drawn_s)
        finally:
            viewer.running = False
            thread.join(10.0)
            viewer._stop_recording(wait=True)
            browser.close()
            pw.stop()
            viewer.sim.close()
            viewer.server.stop()


@pytest.fixture(autouse=True)
def loop_survives(request) -> Iterator[None]:
    if "lab" in request.fixturenames:  # every test starts running, on the Control tab,
        lab: Lab = request.getfixturevalue("lab")  # the heavy arm on the stance PD (a test
        v = lab.viewer  # that needs a policy picks it), the robot in the default view
        v.simp.pause.value = False
        lab.page.get_by_role("tab", name="Control").click()
        running(lab, v.sim.STAND, "heavy")

        def home() -> bool:
            near = np.linalg.norm(v.sim.base_frame()[0][:2]) < 0.5
            return bool(near and np.linalg.norm(v.sim.ee_w - v.sim.target_w) < 0.3)

        if not home():  # pushed or walked away by an earlier test
            v._enqueue(v._reset)
            wait_for(home, 60, "the robot back home after a reset")
    yield
    if "lab" in request.fixturenames:
        lab: Lab = request.getfixturevalue("lab")
        assert lab.thread.is_alive(), "the sim loop thread died"
        assert "rejected" not in lab.viewer.message.content, lab.viewer.message.content


def scene_canvas(page):
    """The 3-D view's canvas: the largest on the page (the Plots tab adds its own)."""
    best, area = page.locator("canvas").first, -1.0
    for c in page.locator("canvas").all():
        box = c.bounding_box()
        if box is not None and box["width"] * box["height"] > area:
            best, area = c, box["width"] * box["height"]
    return best


def running(lab: Lab, policy: str, arm: str | None = None) -> None:
    """Put the sim at ``policy`` (and ``arm``), as the dropdowns would, whatever ran before."""
    v = lab.viewer
    if arm is not None and v.sim.arm != arm:
        v._enqueue(lambda: v._set_arm(arm))
    if v.sim.policy_name != policy:
        v._enqueue(lambda: (v.policy_panel.set_policy(policy), v.policy_panel.show()))
    wait_for(lambda: v.sim.policy_name == policy and (arm is None or v.sim.arm == arm), 60,
             f"{policy} on the {arm} arm")  # fmt: skip


def test_page_loads_and_renders_the_robot(lab: Lab):
    print(f"the page drew the robot {lab.robot_drawn_s:.2f} s after navigation start; first "
          f"server-side render back {lab.first_frame_s:.1f} s after page.goto")  # fmt: skip
    probe = lab.page.evaluate("() => window.__almaDraw")
    # a frame draws the ground and the whole robot, each once (no shadow pass): the median
    # of the last frames (a server-side render request draws the scene once more)
    robot, ground = lab.viewer.robot_triangles, lab.viewer.ground_triangles
    # (frames that drew nothing, which a view moved by an earlier test leaves, are not
    # frames of the scene)
    drawn = [n for n in probe["recent"] if n > 0]
    assert drawn, probe
    frames = float(np.median(drawn))
    assert robot > 1000 and robot + ground <= frames < 1.2 * (robot + ground) + 2e4, probe
    img = lab.client.get_render(240, 320, timeout=60)
    assert img.shape == (240, 320, 3)
    # not a blank canvas: the robot, the grid and the sky differ
    assert img.std() > 10.0 and len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    assert scene_canvas(lab.page).bounding_box() is not None
    for tab in ("Control", "Wrench", "Sim", "Plots", "Record"):
        assert lab.page.get_by_role("tab", name=tab).count() == 1, tab


def test_the_wrench_arrows_show_in_the_default_view(lab: Lab):
    """In the default camera view (the sim paused), hiding the wrench arrows changes a
    visible patch of the rendered frame: they are drawn above the trunk, not buried in
    it."""
    viewer, client = lab.viewer, lab.client
    viewer.simp.pause.value = True
    shown = settled_render(client, "the paused scene")
    viewer.wrench.show_wrench.value = False
    hidden = render_until(client, lambda img: changed_pixels(img, shown) > 200,
                          "the arrows to disappear")  # fmt: skip
    viewer.wrench.show_wrench.value = True
    # back: the patch they left is covered again (the MPC may re-plan while paused, so the
    # arrows need not come back pixel for pixel)
    patch = np.abs(shown - hidden).sum(axis=-1) > 60

    def covered(img: np.ndarray) -> float:
        return float((np.abs(img - hidden).sum(axis=-1) > 60)[patch].mean())

    render_until(client, lambda img: covered(img) > 0.6, "the arrows back")
    # the arrows are one node updated in place: a longer force scale redraws them longer
    scale = viewer.wrench.f_scale.value
    viewer.wrench.f_scale.value = 3.0 * scale
    longer = render_until(client, lambda img: changed_pixels(img, shown) > 200,
                          "longer arrows")  # fmt: skip
    viewer.wrench.f_scale.value = scale
    viewer.simp.pause.value = False
    changed = changed_pixels(shown, hidden)
    moved = changed_pixels(longer, shown)
    print(f"wrench arrows: {changed} of {480 * 640} pixels in the default view, "
          f"{moved} change with a 3x force scale")  # fmt: skip
    assert changed > 200, changed  # measured ~107 at 320 x 240; the robot covers ~3000
    assert moved > 200, moved


def test_the_wrench_legend_draws_each_arrow_colour(lab: Lab):
    """The Wrench tab's legend as the page draws it: a screenshot of it holds pixels of
    every colour its swatches name (boxes drawn by the page, so no emoji font is needed),
    each row beside its text."""
    import io
    import re

    from PIL import Image

    viewer, page = lab.viewer, lab.page
    page.get_by_role("tab", name="Wrench").click()
    legend = page.get_by_text("measured arm force at the mount").locator("xpath=..")
    legend.wait_for()
    colours = [tuple(int(v) for v in m) for m in
               re.findall(r"rgb\((\d+),(\d+),(\d+)\)", viewer.wrench.legend.content)]  # fmt: skip
    assert len(colours) >= 4, viewer.wrench.legend.content
    try:
        img = np.asarray(Image.open(io.BytesIO(legend.screenshot())).convert("RGB")).astype(int)
        missing = {c: int((np.abs(img - np.array(c)).sum(axis=-1) < 30).sum()) for c in colours}
        missing = {c: n for c, n in missing.items() if n < 20}
        assert not missing, f"legend colours drawn in fewer than 20 pixels: {missing}"
        for text in ("predicted force at t+0", "predicted torque", "decoded external force"):
            expect_visible = page.get_by_text(text, exact=False).first
            assert expect_visible.is_visible(), text
    finally:
        page.get_by_role("tab", name="Control").click()


def test_dragging_the_gizmo_moves_the_mpc_target(lab: Lab):
    viewer, page, client = lab.viewer, lab.page, lab.client
    gizmo_w = np.array(viewer.gizmo.position, dtype=float)
    # look at the gizmo from the robot's right side: the x handle points screen-right
    cam_w, up_w = gizmo_w + np.array([0.0, -1.6, 0.25]), np.array([0.0, 0.0, 1.0])
    viewer.simp.pause.value = True  # a still scene, so the view can settle
    camera_at(client, cam_w, gizmo_w)
    client.camera.up_direction = tuple(up_w)
    settled_render(client, "the new view drawn")  # before hit-testing the handle
    box = scene_canvas(page).bounding_box()
    assert box is not None
    fov = float(client.camera.fov)
    # grab the x arrow at 0.75 x scale (clear of the rotation ring and plane handles)
    x_axis = np.array([1.0, 0.0, 0.0])
    start = project_to_css(gizmo_w + 0.75 * 0.25 * x_axis, cam_w, gizmo_w, up_w, fov, box)
    end = project_to_css(gizmo_w + (0.75 * 0.25 + 0.3) * x_axis, cam_w, gizmo_w, up_w, fov, box)
    asked0 = viewer.sim.target_asked_w.copy()
    page.mouse.move(*start)
    # the one fixed wait: the handle picks up the pointer on the page's next pointer-move
    # frame, and nothing the server can read says when it has
    time.sleep(0.2)
    page.mouse.down()
    for k in range(1, 19):
        s = k / 18
        page.mouse.move(start[0] + s * (end[0] - start[0]), start[1] + s * (end[1] - start[1]))
    page.mouse.up()
    wait_for(lambda: np.linalg.norm(viewer.sim.target_asked_w - asked0) > 0.1, 30, "the MPC target")
    wait_for(lambda: np.allclose(viewer.gizmo.position, viewer.sim.target_asked_w, atol=1e-6),
             30, "the last drag update")  # fmt: skip
    viewer.simp.pause.value = False
    moved = viewer.sim.target_asked_w - asked0
    print(f"gizmo drag moved the MPC target by {np.round(moved, 3)} m")
    assert moved[0] > 0.1 and abs(moved[1]) < 0.03 and abs(moved[2]) < 0.03, moved
    np.testing.assert_allclose(viewer.gizmo.position, viewer.sim.target_asked_w, atol=1e-6)


def test_the_control_tab_reads_out_the_end_effector_error(lab: Lab):
    """After the drag, the page shows the end-effector's distance from the target as the
    server computes it, and it falls under 3 cm as the arm gets there."""
    import re

    viewer, page = lab.viewer, lab.page

    def shown_cm() -> float | None:
        text = page.get_by_text("end-effector error:").first.inner_text(timeout=60_000)
        m = re.search(r"end-effector error:\s*([0-9.]+) cm", text)
        return float(m.group(1)) if m else None

    # the readout and the server's value are read a page round trip apart, while the arm
    # still moves: wait for a reading under 3 cm that agrees with the server's
    seen: list[tuple[float | None, float]] = []

    def agrees() -> bool:
        cm = shown_cm()
        seen.append((cm, 100 * viewer.sim.ee_error_m))
        return cm is not None and cm < 3.0 and abs(cm - seen[-1][1]) < 1.0

    try:
        wait_for(agrees, 90, "the end-effector error under 3 cm, as the server has it")
    except AssertionError as e:
        raise AssertionError(f"{e}; last (page cm, server cm): {seen[-5:]}") from None


def test_the_sim_tab_reads_out_pause_one_frame_steps_and_falls(lab: Lab):
    """The Sim tab's readouts as the page shows them: pausing from the page says
    "paused" with the server's sim time; each "step (one frame)" click advances the sim by
    one frame (200 Hz physics, 30 frames/s: 6 or 7 steps) and the page shows the new
    time; the fall count is the server's; unpausing shows a real-time factor again."""
    import re

    viewer, page = lab.viewer, lab.page
    sim = viewer.sim
    page.get_by_role("tab", name="Sim").click()

    def readout() -> tuple[str, float] | None:
        text = page.get_by_text("real-time factor:").first.inner_text(timeout=60_000)
        m = re.search(r"real-time factor: (\S+) \(t = ([0-9.]+) s\)", text)
        return (m.group(1), float(m.group(2))) if m else None

    def shows(state: Callable[[str], bool], t: float | None = None) -> bool:
        r = readout()
        return r is not None and state(r[0]) and (t is None or abs(r[1] - t) < 0.006)

    try:
        _checkbox(page, "pause").click()
        wait_for(lambda: viewer.simp.pause.value, 30, "the pause from the page")
        wait_for(lambda: shows(lambda s: s == "paused", sim.time), 60, "'paused' at the sim time")
        t0 = sim.time
        step = page.get_by_role("button", name="step (one frame)")
        times = [t0]
        for k in range(1, 4):
            step.click()
            # the page shows the frame's end (sim.time alone may be read mid-frame)
            wait_for(lambda: sim.time > times[-1] + 0.02
                     and shows(lambda s: s == "paused", sim.time), 60, f"step {k}")  # fmt: skip
            times.append(sim.time)
        dts = np.diff(times)
        assert np.all(dts >= 6 * 0.005 - 1e-9) and np.all(dts <= 7 * 0.005 + 1e-9), dts
        frames = viewer.frames
        wait_for(lambda: viewer.frames > frames + 10, 30, "ten more frames")
        assert sim.time == times[-1]  # paused: the frames stepped nothing
        falls = page.get_by_text("falls since reset:").first.inner_text()
        assert re.search(rf"falls since reset:\s*{len(sim.falls)}\b", falls), (falls, sim.falls)
    finally:
        if viewer.simp.pause.value:
            _checkbox(page, "pause").click()
            wait_for(lambda: not viewer.simp.pause.value, 30, "the unpause from the page")
    wait_for(lambda: shows(lambda s: re.fullmatch(r"[0-9.]+", s) is not None and float(s) > 0),
             60, "a real-time factor again")  # fmt: skip
    page.get_by_role("tab", name="Control").click()


def test_a_task_is_picked_grasped_and_demonstrated_from_the_task_folder(lab: Lab):
    """The Task folder: picking "carry" builds the tables and the box (the readout says
    where the box is), Grasp far from the handle is refused on the page with the distance,
    Demo starts the script; picking "reach" again clears the scene."""
    from playwright.sync_api import expect

    viewer, page = lab.viewer, lab.page
    page.get_by_text("task", exact=True).click()
    page.get_by_role("option", name="carry", exact=True).click()
    wait_for(lambda: viewer.sim.task_spec.name == "carry", 60, "the task switch")
    assert viewer.sim.model.body("box").id in viewer.handles
    expect(page.get_by_text("box not on the goal table", exact=False)).to_be_visible()
    page.get_by_role("button", name="Grasp").click()
    expect(page.get_by_text("cm from the nearest handle (box_grip)", exact=False)).to_be_visible()
    page.get_by_role("button", name="Demo").click()
    wait_for(lambda: viewer.task_panel.demo is not None, 60, "the demo's start")
    expect(page.get_by_text("demo running", exact=False)).to_be_visible()
    page.get_by_text("task", exact=True).click()
    page.get_by_role("option", name="reach", exact=True).click()
    wait_for(lambda: viewer.sim.task_spec.name == "reach" and viewer.task_panel.demo is None,
             60, "the task switch back")  # fmt: skip
    m = viewer.sim.model
    assert all(m.body_rootid[b] == m.body_rootid[viewer.sim.base_body] for b in viewer.handles)


def test_policy_and_arm_switch_from_the_dropdowns(lab: Lab):
    from playwright.sync_api import expect

    from lab.robot import ARM_CONFIGS

    viewer, page = lab.viewer, lab.page
    running(lab, viewer.sim.STAND, "heavy")
    sim = viewer.sim
    assert sim.policy is None and sim.arm == "heavy"
    page.get_by_text("variant", exact=True).click()  # the variant, then its seed or run
    page.get_by_role("option", name=SNAPSHOTS_GROUP, exact=True).click()
    wait_for(lambda: viewer.sim.policy_name == TINY, 30, "the policy switch")
    page.get_by_text("seed / run", exact=True).click()
    expect(page.get_by_role("option", name="tiny", exact=True)).to_be_visible()
    page.keyboard.press("Escape")
    assert sim.policy is not None
    assert sim.policy.path == lab.policy_root / "runs" / "tiny" / "latest.pt"
    expect(page.locator("em", has_text=TINY)).to_be_visible()  # the status line says so
    heavy_mass = float(sim.model.body_mass.sum())
    page.get_by_text("configuration", exact=True).click()
    page.get_by_role("option", name="light", exact=True).click()
    wait_for(lambda: viewer.sim.arm == "light", 30, "the arm switch")
    assert sim.policy_name == TINY  # the policy survives the rebuild
    assert heavy_mass - float(sim.model.body_mass.sum()) == pytest.approx(3.0, abs=0.01)
    light = ARM_CONFIGS["light"]
    assert light is not None
    expect(page.get_by_text(light.description)).to_be_visible()
    # a picture for humans: the whole robot from the front right, left of the GUI panel
    # (the camera looks 0.45 m to the robot's screen-right), without the WebGL notice
    base_w = sim.base_frame()[0]
    look_w = base_w + 0.45 * np.array([0.81, 0.59, 0.0]) + np.array([0.0, 0.0, 0.1])
    camera_at(lab.client, look_w + np.array([1.6, -2.2, 1.1]), look_w)
    notice = page.locator(".mantine-Notification-closeButton")
    if notice.count():
        notice.first.click()
        expect(notice).to_have_count(0)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "browser_lab.png"))


def test_record_tab_records_a_session_that_reads_back(lab: Lab, tmp_path):
    from playwright.sync_api import expect

    from lab.recording.signals import ROBOT_TOPICS, read_signals

    viewer, page = lab.viewer, lab.page
    running(lab, TINY)  # a policy that trots, so the legs move in the recording
    rec = tmp_path / "session"
    page.get_by_role("tab", name="Record").click()
    # viser's <label for> does not point at its input: find the input beside the label
    path_box = page.locator(
        "xpath=//label[text()='path']/ancestor::div[contains(@class,'mantine-Flex-root')][1]//input"
    )
    path_box.fill(str(rec))
    wait_for(lambda: viewer.record.path.value == str(rec), 30, "the path to reach the server")
    page.get_by_role("button", name="Start recording").click()
    wait_for(lambda: viewer.recorder is not None, 30, "the recording to start")
    t_start = viewer.sim.time
    wait_for(lambda: viewer.sim.time - t_start >= 3.0, 60, "3 s of simulation")
    page.get_by_role("button", name="Stop recording").click()
    wait_for(lambda: viewer.recorder is None, 30, "the recording to stop")
    expect(page.get_by_text("saved", exact=False)).to_be_visible()
    # the scene is drawn from the log in another process; the page says when it is there
    expect(page.get_by_text("replay: ", exact=False)).to_be_visible(timeout=120_000)
    assert (rec / "scene.viser").stat().st_size > 1000
    meta = json.loads((rec / "meta.json").read_text())  # what was running, whatever ran before
    assert (meta["arm"], meta["policy"]) == (viewer.sim.arm, viewer.sim.policy_name)
    by_topic: dict[str, list[dict]] = {}
    for topic, m in read_signals(rec / "signals.mcap"):
        by_topic.setdefault(topic, []).append(m)
    assert set(ROBOT_TOPICS) <= set(by_topic)
    t = np.array([m["t"] for m in by_topic["/state"]])
    assert np.all(np.diff(t) > 0) and t[-1] - t[0] >= 2.5, (len(t), t[0], t[-1])
    assert len(by_topic["/wrench/measured"]) == len(t)
    # the policy trotted: the legs moved and the state stayed finite
    q_legs = np.array([m["q_legs"] for m in by_topic["/state"]])
    assert np.all(np.isfinite(q_legs)) and np.ptp(q_legs, axis=0).max() > 0.01
    # the exports of the last recording, each in a child process the page reports on
    page.get_by_role("button", name="Export for Foxglove").click()
    expect(page.get_by_text("foxglove.mcap", exact=False)).to_be_visible(timeout=180_000)
    assert (rec / "foxglove.mcap").stat().st_size > 100_000  # the meshes are in it
    page.get_by_role("button", name="Export MP4 of the last recording").click()
    expect(page.get_by_text("clip.mp4", exact=False)).to_be_visible(timeout=300_000)
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(rec / "clip.mp4"))
    size = tuple(next(gen)["size"])
    n_frames = sum(1 for _ in gen)
    assert size == (960, 540) and n_frames >= 2.5 * 30, (size, n_frames)  # 30 fps of >2.5 s


def test_a_bad_value_in_a_number_box_leaves_the_value_in_force_in_sight(lab: Lab):
    """Text the push-force box cannot parse ("abc", "NaN", "") never reaches the server
    as a change, and once the box loses focus it shows the value in force again (100); the
    Push folder's "in force" line keeps saying what the sim uses, and a push then uses it.
    "1e9" arrives as 19 (the box drops the "e") and "-5" as 0 (clamped to the slider's
    range), and the line follows."""
    import re

    from playwright.sync_api import expect

    viewer, page = lab.viewer, lab.page
    page.get_by_role("tab", name="Control").click()

    def number_box(label: str):
        return page.locator(
            f"xpath=//label[text()='{label}']/ancestor::div[contains(@class,'mantine-Flex-root')]"
            "[1]//input[not(@type='hidden')]"
        )

    box, duration = number_box("force (N)"), number_box("duration (s)")
    line = page.get_by_text(re.compile(r"in force: \d+ N toward"))
    for text, want in (("abc", 100), ("NaN", 100), ("", 100), ("1e9", 19), ("-5", 0)):
        # a blank box keeps its text until the value it holds changes: 100 again after a
        # blank would not refill it, 90 and then 100 does
        viewer.push.force.value = 90.0
        expect(box).to_have_value("90")
        viewer.push.force.value = 100.0
        expect(box).to_have_value("100")
        expect(line).to_contain_text("100 N toward")
        box.click()
        box.press("Control+a")
        box.press("Backspace")
        if text:
            box.type(text)
        box.press("Tab")
        if want == 100:
            expect(box).to_have_value("100")  # the value in force, back in the box
            # the page's edits reach the server in order: once a later edit has arrived,
            # anything this box sent has too
            marker = 0.7 if viewer.push.duration.value != 0.7 else 0.8
            duration.click()
            duration.press("Control+a")
            duration.type(f"{marker}")
            duration.press("Tab")
            wait_for(lambda m=marker: viewer.push.duration.value == m, 30, "the later edit")
        else:
            wait_for(lambda w=want: viewer.push.force.value == w, 30, f"{text!r} -> {want}")
        expect(line).to_contain_text(f"{want} N toward")
        assert viewer.push.force.value == want, (text, viewer.push.force.value)
    # a blank box, and the push is the one in force
    viewer.push.force.value, viewer.push.duration.value = 40.0, 0.5  # a gentle push
    expect(box).to_have_value("40")
    box.click()
    box.press("Control+a")
    box.type("abc")
    box.press("Tab")
    expect(box).to_have_value("40")
    expect(line).to_contain_text("40 N toward")
    page.get_by_role("button", name="Push", exact=True).click()
    wait_for(lambda: viewer.sim.push is not None, 30, "the push")
    push = viewer.sim.push
    assert push is not None
    assert np.linalg.norm(push.force_world) == pytest.approx(40.0, abs=1e-6)
    assert push.duration == pytest.approx(0.5)


def _checkbox(page, label: str):
    return page.locator(
        f"xpath=//label[text()='{label}']/ancestor::div[contains(@class,'mantine-Flex-root')]"
        "[1]//input[@type='checkbox']"
    )


def _red_pixels(png: bytes) -> int:
    """Pixels of a screenshot that are red (the tilt series' stroke, anti-aliased)."""
    import io

    from PIL import Image

    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    return int(np.sum((a[..., 0] > 180) & (a[..., 1] < 110) & (a[..., 2] < 110)))


def test_compare_mode_shows_two_robots_under_one_push(lab: Lab):
    """Compare mode switched on from the Control tab: the second robot runs the variant
    picked in the dropdown, the panel's table names both policies, one Push acts on both
    with the same force in each base frame, the twin's meshes are drawn 3 m aside, its
    series reach the plots (red tilt pixels in the first plot's canvas), and switching it
    off removes it. Screenshots for humans: ``compare_push.png``, ``compare_plots.png``."""

    viewer, page = lab.viewer, lab.page
    page.get_by_role("tab", name="Control").click()
    page.get_by_text("its variant", exact=True).click()
    page.get_by_role("option", name=TINY, exact=True).click()
    wait_for(lambda: viewer.compare.policy.value == TINY, 30, "the variant pick")
    _checkbox(page, "second robot").click()
    wait_for(lambda: viewer.twin is not None and viewer.twin.policy_name == TINY, 90,
             "the second robot")  # fmt: skip
    twin = viewer.twin
    try:
        _compare_checks(lab, twin)
    finally:
        if viewer.twin is not None:  # off, as found, whatever failed
            viewer._enqueue(viewer._stop_twin)
            wait_for(lambda: viewer.twin is None, 30, "compare mode off")


def _record_push_frames(*sims) -> dict[int, np.ndarray]:
    """Wrap each sim's ``start_push`` to record its base rotation at the call: the
    robots turn while the push acts, so a later ``base_frame()`` would not be the one
    the GUI's base-frame force was turned by."""
    frames: dict[int, np.ndarray] = {}
    for sim in sims:
        start = sim.start_push

        def recording(*args, _sim=sim, _start=start, **kwargs):
            frames[id(_sim)] = _sim.base_frame()[1].copy()
            return _start(*args, **kwargs)

        sim.start_push = recording
    return frames


def _compare_checks(lab: Lab, twin) -> None:
    from playwright.sync_api import expect

    from lab.app.compare import OFFSET_W

    viewer, page = lab.viewer, lab.page
    row = page.get_by_role("row").filter(has=page.get_by_role("cell", name="policy", exact=True))
    expect(row.get_by_role("cell")).to_have_text(["policy", viewer.sim.policy_name, TINY])
    wait_for(lambda: twin.time > 1.0, 60, "the second robot stepping")
    since = [s.time - s.reset_time for s in (viewer.sim, twin)]
    assert abs(since[0] - since[1]) < 0.05, since  # lockstep since both were reset
    viewer.push.force.value, viewer.push.duration.value = 60.0, 1.0
    frames = _record_push_frames(viewer.sim, twin)
    page.get_by_role("button", name="Push", exact=True).click()
    wait_for(lambda: viewer.sim.push is not None and twin.push is not None, 30, "the pushes")
    want_b = viewer.push.force_b()
    for sim in (viewer.sim, twin):  # the same force in each base frame as it was then
        assert sim.push is not None
        f_b = frames[id(sim)].T @ sim.push.force_world
        np.testing.assert_allclose(f_b, want_b, atol=1e-6)
        assert np.linalg.norm(sim.push.force_world) == pytest.approx(60.0, abs=1e-6)
        del sim.start_push  # the class's method again
    base_id = twin.base_body
    node = viewer.twin_view.handles[base_id]
    want = twin.base_frame()[0] + OFFSET_W
    wait_for(lambda: np.linalg.norm(np.asarray(node.position) - (twin.base_frame()[0] + OFFSET_W))
             < 0.05, 10, "the twin's base node 3 m aside")  # fmt: skip
    assert np.linalg.norm(np.asarray(node.position)[1] - want[1]) < 0.1
    camera_at(lab.client, (3.4, -1.4, 1.9), (0.0, 1.5, 0.3))
    notice = page.locator(".mantine-Notification-closeButton")
    if notice.count():
        notice.first.click()
        expect(notice).to_have_count(0)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "compare_push.png"))
    page.get_by_role("tab", name="Plots").click()
    page.locator(".uplot canvas").first.wait_for()
    wait_for(lambda: len(viewer.plots.shown()) > 20, 30, "samples in the window")
    b = viewer.plots.shown()[:, 24:]
    assert np.isfinite(b[-10:]).all()
    # the plot's last B tilt sample is the twin's tilt (read a frame apart: wait to agree)
    wait_for(lambda: abs(viewer.plots.shown()[-1, 24] - twin.tilt_deg) < 5.0, 30,
             "B's tilt in the plot samples")  # fmt: skip
    tilt = "base tilt and roll/pitch rate"
    wait_for(lambda: len(_charts(page).get(tilt, {}).get("labels", [])) == 5, 30,
             "the second robot's series in the tilt plot")  # fmt: skip
    assert _charts(page)[tilt]["labels"][3:] == ["B tilt (deg)", "B roll/pitch rate (rad/s)"]
    plot = page.locator(".uplot canvas").first
    wait_for(lambda: _red_pixels(plot.screenshot()) > 30, 30, "red tilt series in the plot")
    page.screenshot(path=str(ARTIFACTS / "compare_plots.png"))
    page.get_by_role("tab", name="Control").click()
    _checkbox(page, "second robot").click()
    wait_for(lambda: viewer.twin is None, 30, "compare mode off")
    assert not viewer.twin_view.handles
    expect(page.get_by_text("compare mode off")).to_be_visible()


def _charts(page) -> dict[str, dict]:
    """What the page's uPlot charts hold, by title: series labels, x range shown (xmin,
    xmax), samples (n) and their first and last x (x0, x1)."""
    return page.evaluate(
        """() => {
        const u = window.__viserTestpoints?.uplots;
        if (!u) return {};
        const out = {};
        for (const e of (u instanceof Map ? [...u.values()] : Object.values(u))) {
            const c = e.chart, title = c.root.querySelector('.u-title')?.textContent ?? '';
            const xs = c.data[0];
            out[title] = {labels: c.series.map(s => s.label), xmin: c.scales.x.min,
                          xmax: c.scales.x.max, n: xs.length, x0: xs[0],
                          x1: xs[xs.length - 1]};
        }
        return out;
    }"""
    )


def test_the_plots_draw_their_series_in_the_canvas(lab: Lab):
    """Without a decoded wrench (the stance policy) and without a second robot, every
    plot carries only series with data: the first plot's canvas holds red pixels (its
    tilt series), the charts' x ranges cover the server's last samples, and the wrench
    plot has no "decoded" series (an all-NaN series blanks a whole uPlot chart)."""
    viewer, page = lab.viewer, lab.page
    page.get_by_role("tab", name="Plots").click()
    plot = page.locator(".uplot canvas").first
    plot.wait_for()
    wait_for(lambda: len(viewer.plots.shown()) > 20, 30, "samples in the window")
    try:
        wait_for(lambda: _red_pixels(plot.screenshot()) > 30, 30, "red tilt series")
        charts = _charts(page)
        wrench = charts["wrench on the base: predicted (t+0), measured, decoded"]
        assert not any("decoded" in label for label in wrench["labels"]), wrench
        tilt = charts["base tilt and roll/pitch rate"]
        assert tilt["labels"] == ["t (s)", "tilt (deg)", "roll/pitch rate (rad/s)"], tilt
        w = float(viewer.plots.window.value)
        # the x axis: sim seconds before now, the whole window, the samples filling it
        assert (tilt["xmin"], tilt["xmax"], tilt["x1"]) == (-w, 0, 0), tilt
        assert tilt["x0"] < -0.8 * w and tilt["n"] > 20, tilt
    finally:
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "plots.png"))
        page.get_by_role("tab", name="Control").click()


def test_a_recording_replays_in_the_browser(lab: Lab, tmp_path):
    """``python app.py --replay`` on a recording without ``scene.viser`` (as a killed
    session leaves it) draws the scene, serves it, and viser's player in chromium plays
    it: its timeline advances (by 2 s within a minute; its pace follows the machine's
    load, so it is not asserted)."""
    import subprocess
    import sys

    from test_scene_file import _fake_recording

    from lab.recording.reconstruct import free_port

    rec = tmp_path / "rec"
    _fake_recording(rec, 900)  # 30 s
    port = free_port()
    srv = subprocess.Popen(
        [sys.executable, "app.py", "--replay", str(rec), "--port", str(port)],
        cwd=Path(__file__).resolve().parents[1], stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    page = None
    try:
        out = []
        while not any("open http" in line for line in out):
            line = srv.stdout.readline() if srv.stdout else ""
            assert line, "".join(out)
            out.append(line)
        assert any("rebuilding it from signals.mcap" in line for line in out), out
        assert (rec / "scene.viser").is_file()
        page = lab.page.context.browser.new_page(viewport=VIEWPORT)  # the module's chromium
        page.goto(f"http://127.0.0.1:{port}/?playbackPath=/recording.viser", timeout=120_000)
        page.wait_for_selector("canvas", timeout=120_000)
        timeline = page.locator("input[type=hidden]").first

        def now() -> float:
            return float(timeline.input_value() or "nan")

        wait_for(lambda: now() > 0.5, 60, "the playback to start")
        t0 = now()
        # it plays on (its pace depends on the machine's load: software WebGL on 2 cores)
        wait_for(lambda: now() > t0 + 2.0, 60, "the playback to advance by 2 s")
    finally:
        if page is not None:
            page.close()
        srv.terminate()
        srv.wait(10)
