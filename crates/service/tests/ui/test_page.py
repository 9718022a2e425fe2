"""The page at GET /ui in headless Chromium, driven by Playwright, against the real server.

The Rust test `ui::the_page_works_in_a_real_browser` starts `clearance serve` with a token,
creates the environments and runs this file with:

- CLEARANCE_UI_URL: the server's base URL; CLEARANCE_UI_TOKEN: its API token;
- CLEARANCE_UI_ENV: a GP environment of the quickstart's scene (7 joints, a hexagon);
- CLEARANCE_UI_ENV3D: a robot given by URDF among 3D obstacles (a turning arm with a sliding
  hand, a sphere and a point cloud);
- CLEARANCE_UI_PANDA: the README's Panda example (examples/panda_environment.json);
- CLEARANCE_UI_SCREENSHOTS: where the screenshots go;
- CLEARANCE_CHROMIUM: the browser (Debian's chromium; Playwright's own download is not used).

Every test fails on any console error or uncaught exception of the page, except the errors a
test provokes on purpose (a refused token).
"""

import json
import os
import urllib.error
import urllib.request

import pytest
from playwright.sync_api import expect, sync_playwright

URL = os.environ["CLEARANCE_UI_URL"].rstrip("/")
TOKEN = os.environ["CLEARANCE_UI_TOKEN"]
ENV = os.environ["CLEARANCE_UI_ENV"]
ENV3D = os.environ["CLEARANCE_UI_ENV3D"]
PANDA = os.environ["CLEARANCE_UI_PANDA"]
SHOTS = os.environ["CLEARANCE_UI_SCREENSHOTS"]
CHROMIUM = os.environ.get("CLEARANCE_CHROMIUM", "/usr/bin/chromium")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
# the README's planning example
START = [-0.5, 0, 0, 0, 0, 0, 0]
GOAL = [1.2, 0, 0, 0, 0, 0, 0]


def api(method, path, body=None, token=TOKEN):
    """The server's JSON answer, directly (not through the page)."""
    headers = {"content-type": "application/json"}
    if token:
        headers["authorization"] = f"Bearer {token}"
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(URL + path, data=data, method=method, headers=headers)
    with urllib.request.urlopen(request, timeout=60) as answer:
        return answer.status, json.loads(answer.read() or b"null")


def status_of(path, token=None):
    try:
        request = urllib.request.Request(URL + path)
        if token:
            request.add_header("authorization", f"Bearer {token}")
        with urllib.request.urlopen(request, timeout=30) as answer:
            return answer.status
    except urllib.error.HTTPError as e:
        return e.code


@pytest.fixture(scope="module")
def context(tmp_path_factory):
    profile = tmp_path_factory.mktemp("chromium-profile")
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(profile),
            executable_path=CHROMIUM,
            headless=True,
            args=FLAGS,
            viewport={"width": 1440, "height": 1000},
        )
        yield ctx
        ctx.close()


class Tab:
    """A page (its own session storage) and the console errors it logged."""

    def __init__(self, page):
        self.page = page
        self.errors = []
        self.allowed = []
        page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: self.errors.append(f"uncaught: {e}"))

    def unexpected_errors(self):
        return [e for e in self.errors if not any(a in e for a in self.allowed)]


@pytest.fixture
def tab(context):
    t = Tab(context.new_page())
    yield t
    errors = t.unexpected_errors()
    t.page.close()
    assert not errors, f"console errors: {errors}"


def shot(page, name, **options):
    os.makedirs(SHOTS, exist_ok=True)
    page.screenshot(path=os.path.join(SHOTS, name), **options)


def log_in(tab, env=ENV):
    page = tab.page
    page.goto(f"{URL}/ui#env={env}")
    page.fill("#token-input", TOKEN)
    page.press("#token-input", "Enter")
    expect(page.locator(f"#env-table tr[data-name='{env}']")).to_be_visible()
    wait_probed(page)
    return page


def wait_probed(page):
    page.wait_for_function(
        "() => document.body.dataset.probe === 'idle' && document.getElementById('out-distance').dataset.value !== undefined"
    )


def sliders(page, dof=7):
    """The configuration the sliders stand for; each slider shows it to its step."""
    q = json.loads(page.get_attribute("#sliders", "data-q"))
    assert len(q) == dof
    for i, v in enumerate(q):
        assert abs(float(page.input_value(f"#joint-{i}")) - v) <= 0.005 + 1e-9, (i, v)
    return q


def shown(page, cell):
    return float(page.get_attribute(f"#{cell}", "data-value"))


def check_readouts_equal_the_api(page, threshold=0.2, env=ENV, dof=7):
    """The readouts are the API's answers at the sliders' configuration, bit for bit."""
    q = sliders(page, dof)
    page.wait_for_function("(q) => document.body.dataset.probedAt === JSON.stringify(q)", arg=q)
    wait_probed(page)
    _, model = api("POST", f"/v1/environments/{env}/query", {"configurations": [q], "confidence": 0.95})
    _, exact = api("POST", f"/v1/environments/{env}/query", {"configurations": [q], "mode": "exact"})
    assert shown(page, "out-distance") == model["distance"][0]
    assert shown(page, "out-std") == model["std"][0]
    assert shown(page, "out-lower") == model["lower_bound"][0]
    assert shown(page, "out-exact") == exact["distance"][0]
    assert page.text_content("#out-distance") == f"{model['distance'][0]:.4f}"
    source = "model" if model["lower_bound"][0] >= threshold else "oracle"
    assert page.get_attribute("#out-source", "data-value") == source
    return q, model, exact


def scene_colours(page):
    """How many colours a sample of the scene's canvas holds."""
    return page.evaluate(
        """() => { const c = document.getElementById('scene');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        const seen = new Set(); for (let i = 0; i < d.length; i += 4 * 97) seen.add(d[i] << 16 | d[i+1] << 8 | d[i+2]);
        return seen.size; }"""
    )


def scene_pixels(page):
    """A digest of the scene's canvas."""
    return page.evaluate(
        """() => { const c = document.getElementById('scene');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let h = 0; for (let i = 0; i < d.length; i += 7) h = (h * 31 + d[i]) >>> 0;
        return h; }"""
    )


def view_of(page):
    return json.loads(page.get_attribute("#scene", "data-view"))


def test_the_page_asks_for_the_token_and_keeps_it_out_of_the_address(tab):
    page = tab.page
    # the page's own files need no token, its data does
    assert status_of("/ui") == 200 and status_of("/ui/app.js") == 200 and status_of("/ui/app.css") == 200
    assert status_of(f"/ui/api/environments/{ENV}/scene") == 401
    assert status_of(f"/ui/api/environments/{ENV}/scene", TOKEN) == 200
    page.goto(f"{URL}/ui")
    expect(page.locator("#token-panel")).to_be_visible()
    expect(page.locator("#app")).to_be_hidden()
    tab.allowed.append("401")
    page.fill("#token-input", "not-the-token")
    page.press("#token-input", "Enter")
    expect(page.locator("#token-error")).to_contain_text("refused")
    assert page.evaluate("sessionStorage.getItem('clearance.token')") is None
    page.fill("#token-input", TOKEN)
    page.press("#token-input", "Enter")
    row = page.locator(f"#env-table tr[data-name='{ENV}']")
    expect(row).to_be_visible()
    _, state = api("GET", f"/v1/environments/{ENV}")
    cells = row.locator("td")
    expect(cells.nth(1)).to_have_text(state["kind"])
    expect(cells.nth(2)).to_have_text(str(state["model_version"]))
    expect(cells.nth(3)).to_have_text(str(state["samples"]))
    expect(cells.nth(4)).to_have_text("ready")
    assert page.evaluate("sessionStorage.getItem('clearance.token')") == TOKEN
    assert TOKEN not in page.url
    wait_probed(page)
    # a reload keeps the token for this tab; "forget" drops it
    page.reload()
    expect(row).to_be_visible()
    page.click("#forget-token")
    expect(page.locator("#token-panel")).to_be_visible()
    assert page.evaluate("sessionStorage.getItem('clearance.token')") is None


def test_sliders_move_the_arm_and_the_readouts_are_the_apis_answers(tab):
    page = log_in(tab)
    check_readouts_equal_the_api(page)
    # the README's configuration near the hexagon: the hybrid goes to the sensor
    for i, v in enumerate([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]):
        page.fill(f"#joint-{i}-value", str(v))
        page.press(f"#joint-{i}-value", "Tab")
    _, model, _ = check_readouts_equal_the_api(page)
    assert model["lower_bound"][0] < 0.2
    expect(page.locator("#out-source")).to_contain_text("sensor")
    # by keyboard: the base joint turns away from the hexagon
    page.focus("#joint-0")
    for _ in range(40):
        page.keyboard.press("ArrowRight")
    q, model, _ = check_readouts_equal_the_api(page)
    assert abs(q[0] - 0.5) < 1e-9, q
    # the arm is drawn: the scene's canvas is not blank
    assert scene_colours(page) > 8
    shot(page, "probe.png", full_page=True)


def test_a_slice_shows_the_mean_the_bound_and_where_the_bound_is_wrong(tab):
    page = log_in(tab)
    page.select_option("#slice-n", "48")
    page.evaluate("document.activeElement && document.activeElement.blur()")
    page.keyboard.press("s")
    page.wait_for_function("() => document.body.dataset.slice === 'done'", timeout=60_000)
    summary = page.locator("#slice-summary")
    expect(summary).to_contain_text("of 2304 cells")
    # the same grid asked directly: the page's count of cells where the bound claims the
    # threshold and the exact distance is below it
    n, threshold = 48, 0.2
    _, scene = api("GET", f"/ui/api/environments/{ENV}/scene")
    (lo0, hi0), (lo1, hi1) = scene["joint_limits"][0], scene["joint_limits"][1]
    base = sliders(page)
    grid = []
    for r in range(n):
        vy = hi1 - ((r + 0.5) / n) * (hi1 - lo1)
        for c in range(n):
            vx = lo0 + ((c + 0.5) / n) * (hi0 - lo0)
            q = list(base)
            q[0], q[1] = vx, vy
            grid.append(q)
    _, model = api("POST", f"/v1/environments/{ENV}/query", {"configurations": grid, "confidence": 0.95})
    _, exact = api("POST", f"/v1/environments/{ENV}/query", {"configurations": grid, "mode": "exact"})
    wrong = sum(1 for b, t in zip(model["lower_bound"], exact["distance"]) if b >= threshold and t < threshold)
    conservative = sum(1 for b, t in zip(model["lower_bound"], exact["distance"]) if b < threshold <= t)
    assert int(page.get_attribute("#slice-summary", "data-wrong")) == wrong
    assert int(page.get_attribute("#slice-summary", "data-conservative")) == conservative
    colours = page.evaluate(
        """() => ['slice-mean', 'slice-lower', 'slice-truth'].map((id) => {
        const c = document.getElementById(id);
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        const seen = new Set(); for (let i = 0; i < d.length; i += 4 * 13) seen.add(d[i] << 16 | d[i+1] << 8 | d[i+2]);
        return seen.size; })"""
    )
    assert all(k > 20 for k in colours), colours
    # a click on a map moves the arm there
    before = sliders(page)
    page.locator("#slice-mean").click(position={"x": 60, "y": 220})
    after = sliders(page)
    assert after[0] != before[0] and after[1] != before[1] and after[2:] == before[2:]
    check_readouts_equal_the_api(page)
    shot(page, "slice.png", full_page=True)


def test_a_plan_is_animated_with_its_check_points_and_verdict(tab):
    page = log_in(tab)
    page.fill("#plan-start", ", ".join(map(str, START)))
    page.fill("#plan-goal", ", ".join(map(str, GOAL)))
    page.fill("#plan-dmin", "0.2")
    page.select_option("#plan-mode", "model")
    page.evaluate("document.activeElement && document.activeElement.blur()")
    with page.expect_response(lambda r: r.url.endswith("/plan"), timeout=120_000) as info:
        page.keyboard.press("p")
    response = info.value
    assert response.status == 200
    assert response.request.headers.get("authorization") == f"Bearer {TOKEN}"
    assert TOKEN not in response.request.url
    answer = response.json()
    page.wait_for_function("() => document.body.dataset.plan === 'done'", timeout=60_000)
    assert answer["path"][0] == START and answer["path"][-1] == GOAL
    assert len(answer["checks"]) == answer["check_points"] > 0
    verdict = page.locator("#plan-verdict")
    assert page.get_attribute("#plan-verdict", "data-certified") == str(answer["certified"]).lower()
    expect(verdict).to_contain_text("Certified" if answer["certified"] else "Not certified")
    sensor = sum(1 for c in answer["checks"] if c["source"] == "sensor")
    expect(page.locator("#plan-facts")).to_contain_text(f"{answer['check_points']} ({sensor} read by the sensor)")
    frames = int(page.get_attribute("#plan-frame", "max"))
    assert frames >= len(answer["path"]) - 1
    page.keyboard.press(" ")
    page.wait_for_function("() => Number(document.body.dataset.frame) > 5")
    shot(page, "plan.png", full_page=True)
    page.wait_for_function(f"() => Number(document.body.dataset.frame) === {frames}", timeout=60_000)
    # the last frame is the goal: to the sliders, and the readouts follow
    page.click("#plan-to-sliders")
    assert sliders(page) == pytest.approx(GOAL, abs=1e-9)
    check_readouts_equal_the_api(page)


def test_a_plan_is_cancelled_by_escape(tab):
    page = log_in(tab)
    page.fill("#plan-start", ", ".join(map(str, START)))
    page.fill("#plan-goal", ", ".join(map(str, GOAL)))
    page.select_option("#plan-mode", "hybrid")
    page.click("#plan-submit")
    page.keyboard.press("Escape")
    page.wait_for_function("() => ['cancelled', 'done'].includes(document.body.dataset.plan)", timeout=60_000)
    expect(page.locator("#plan-submit")).to_be_enabled()


def test_a_robot_given_by_urdf_is_drawn_in_3d_and_its_readouts_are_the_apis(tab):
    page = log_in(tab, ENV3D)
    _, scene = api("GET", f"/ui/api/environments/{ENV3D}/scene")
    assert scene["dimensions"] == 3
    expect(page.locator("#scene-caption")).to_contain_text("3 collision shape(s) of the robot")
    # the robot, the sphere, the cloud and the samples are drawn
    assert scene_colours(page) > 8
    check_readouts_equal_the_api(page, env=ENV3D, dof=2)
    # by keyboard: the arm turns; the readouts are the API's at the new configuration and the
    # picture moved
    before = scene_pixels(page)
    page.focus("#joint-0")
    for _ in range(30):
        page.keyboard.press("ArrowRight")
    q, _, _ = check_readouts_equal_the_api(page, env=ENV3D, dof=2)
    assert abs(q[0] - 0.3) < 1e-9, q
    assert scene_pixels(page) != before
    # the hand slid towards the sphere at (0, 1, 0): typed into the prismatic joint's number
    page.fill("#joint-0-value", "1.2")
    page.press("#joint-0-value", "Tab")
    page.fill("#joint-1-value", "-0.2")
    page.press("#joint-1-value", "Tab")
    q, model, exact = check_readouts_equal_the_api(page, env=ENV3D, dof=2)
    assert q == [1.2, -0.2], q
    _, posed = api("POST", f"/ui/api/environments/{ENV3D}/pose", {"configurations": [q]})
    assert posed["poses"][0]["closest"]["distance"] == exact["distance"][0]
    assert posed["poses"][0]["closest"]["obstacle"] == 0
    shot(page, "urdf.png", full_page=True)
    # the view orbits by mouse drag, zooms by the wheel, and by keys with the view focused
    box = page.locator("#scene").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    view, pixels = view_of(page), scene_pixels(page)
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + 90, cy + 30, steps=6)
    page.mouse.up()
    dragged = view_of(page)
    assert dragged["yaw"] == pytest.approx(view["yaw"] - 0.9, abs=1e-9), (view, dragged)
    assert dragged["pitch"] == pytest.approx(view["pitch"] + 0.3, abs=1e-9), (view, dragged)
    assert scene_pixels(page) != pixels
    page.mouse.wheel(0, 200)
    page.wait_for_function("(d) => JSON.parse(document.getElementById('scene').dataset.view).distance > d", arg=dragged["distance"])
    page.focus("#scene")
    page.keyboard.press("ArrowLeft")
    assert view_of(page)["yaw"] == pytest.approx(dragged["yaw"] + 0.1, abs=1e-9)
    zoomed = view_of(page)["distance"]
    page.keyboard.press("+")
    assert view_of(page)["distance"] == pytest.approx(zoomed * 0.85)
    page.keyboard.press("0")
    assert view_of(page) == view
    shot(page, "urdf-orbit.png", clip=box)
    # the planner plans for planar arms only so far: the form says so and cannot be sent
    expect(page.locator("#plan-unavailable")).to_be_visible()
    expect(page.locator("#plan-submit")).to_be_disabled()
    # a slice over the two joints is the API's
    page.select_option("#slice-n", "32")
    page.evaluate("document.activeElement && document.activeElement.blur()")
    page.keyboard.press("s")
    page.wait_for_function("() => document.body.dataset.slice === 'done'", timeout=60_000)
    expect(page.locator("#slice-summary")).to_contain_text("of 1024 cells")
    assert int(page.get_attribute("#slice-summary", "data-wrong")) >= 0
    shot(page, "urdf-slice.png", full_page=True)


def test_the_panda_is_drawn_at_its_ready_pose(tab):
    page = log_in(tab, PANDA)
    _, scene = api("GET", f"/ui/api/environments/{PANDA}/scene")
    shapes = len(scene["robot_shapes"])
    expect(page.locator("#scene-caption")).to_contain_text(f"{shapes} collision shape(s) of the robot")
    ready = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
    for i, v in enumerate(ready):
        page.fill(f"#joint-{i}-value", str(v))
        page.press(f"#joint-{i}-value", "Tab")
    q, _, exact = check_readouts_equal_the_api(page, env=PANDA, dof=7)
    assert q == ready, q
    assert exact["distance"][0] > 0.05
    assert scene_colours(page) > 8
    shot(page, "panda.png", clip=page.locator("#scene").bounding_box())
