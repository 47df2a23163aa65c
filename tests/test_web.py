"""``lightgluestick web``: the matching page, driven in a real browser (Playwright and Debian's Chromium).

The browser tests start the page in this process (so that a limit can be monkeypatched), open it in
Chromium with every request outside the page's own address refused and recorded, load the example pair,
match, compare the counts and the downloaded JSON with :class:`Pipeline` on the same images and options,
and upload a file that is not an image and one over the pixel limit. Without Chromium (or Playwright, or
Gradio) they are skipped; ``LIGHTGLUESTICK_REQUIRE_BROWSER=1`` makes that a failure.
``LIGHTGLUESTICK_WRITE_SCREENSHOT=1`` writes the page's screenshot to docs/web.png.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from lightgluestick import cli, web
from lightgluestick.paths import DEMO_PAIR

REPO = Path(__file__).resolve().parents[1]
SMALL = {"max_keypoints": 256, "max_lines": 64, "resize": 640}  # small, for speed


# --------------------------------------------------------------------------- without a browser

def test_web_without_gradio_names_the_extra_and_exits_2(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "gradio", None)  # `import gradio` raises ImportError
    assert cli.main(["web", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert 'pip install "lightgluestick[web]"' in err and len(err.strip().splitlines()) == 1


def test_cli_imports_neither_the_page_nor_gradio():
    """Importing the CLI imports neither; parsing ``web`` imports the page's module but not Gradio."""
    code = ("import sys, lightgluestick.cli as c; a = 'lightgluestick.web' in sys.modules; c.build_parser(['web']); "
            "print(a, 'lightgluestick.web' in sys.modules, 'gradio' in sys.modules)")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "True", "False"]


def test_web_options_are_validated_up_front(capsys):
    assert cli.main(["web", "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err
    assert cli.main(["web", "--queue-size", "0"]) == 2
    assert "--queue-size" in capsys.readouterr().err
    with pytest.raises(ValueError, match="port"):
        web.start(port=-1)


def test_the_page_defaults_are_the_pipelines():
    import inspect

    from lightgluestick import FrontendConfig, Pipeline
    from lightgluestick.geometry import estimate_homography

    d = web.default_options()
    c = FrontendConfig()
    assert (d.features, d.max_keypoints, d.max_lines, d.resize) == (c.features, c.max_keypoints, c.max_lines, c.resize)
    params = inspect.signature(Pipeline.__init__).parameters
    for name in ("filter_threshold", "depth_confidence", "width_confidence"):
        assert getattr(d, name) is None is params[name].default  # None: the checkpoint's value, as Pipeline()
    assert d.ransac_threshold == inspect.signature(estimate_homography).parameters["threshold"].default
    for bad in (dict(features="sift"), dict(max_keypoints=-3), dict(filter_threshold=1.5),
                dict(depth_confidence=0), dict(resize=0), dict(ransac_threshold=0), dict(rotations=0)):
        with pytest.raises(ValueError):
            web.MatchOptions(**bad).validate()


def test_uploads_go_through_the_decode_guard(tmp_path, monkeypatch):
    junk = tmp_path / "notes.txt"
    junk.write_text("not pixels")
    with pytest.raises(web.UploadError) as e:
        web.read_picture(str(junk), "notes.txt", "image 1", tmp_path)
    assert "Image 1 ('notes.txt') is not an image" in str(e.value) and str(tmp_path) not in str(e.value)
    pic = web.read_picture(str(DEMO_PAIR[0]), DEMO_PAIR[0].name, "image 1", tmp_path)
    assert Path(pic.preview).is_file() and max(pic.size) > web.PREVIEW_SIDE
    from lightgluestick import io

    monkeypatch.setattr(io, "MAX_DECODE_PIXELS", 1000)  # the limit, low: no huge file needed
    with pytest.raises(web.UploadError, match=r"Image 2 \('big.jpg'\) is too large"):
        web.read_picture(str(DEMO_PAIR[1]), "big.jpg", "image 2", tmp_path)


# --------------------------------------------------------------------------- in the browser

def _chromium():
    """Debian's Chromium (or ``$LIGHTGLUESTICK_CHROMIUM``); None when there is none."""
    given = os.environ.get("LIGHTGLUESTICK_CHROMIUM")
    if given:
        return given if Path(given).is_file() else None
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def _browser_or_skip():
    missing = []
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append('Playwright (pip install "lightgluestick[test]")')
    try:
        import gradio  # noqa: F401
    except ImportError:
        missing.append(f"Gradio ({web.WEB_EXTRA})")
    chromium = _chromium()
    if chromium is None:
        missing.append("Chromium (apt-get install chromium, or set LIGHTGLUESTICK_CHROMIUM)")
    if missing:
        reason = "the browser test needs " + ", ".join(missing)
        if os.environ.get("LIGHTGLUESTICK_REQUIRE_BROWSER") == "1":
            pytest.fail(reason + " (LIGHTGLUESTICK_REQUIRE_BROWSER=1)")
        pytest.skip(reason)
    return chromium


@pytest.fixture(scope="module")
def server():
    chromium = _browser_or_skip()
    s = web.start(device="cpu", queue_size=4)
    s.chromium = chromium
    yield s
    s.close()


@pytest.fixture(scope="module")
def browser_page(server):
    from playwright.sync_api import sync_playwright

    outside = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=server.chromium, headless=True)
        page = browser.new_page(viewport={"width": 1100, "height": 1500}, accept_downloads=True)
        page.set_default_timeout(30_000)

        def only_the_page(route):  # the page must work with no network: nothing leaves it
            if route.request.url.startswith(server.url.rstrip("/")):
                route.continue_()
            else:
                outside.append(route.request.url)
                route.abort()

        page.route("**/*", only_the_page)
        page.goto(server.url)
        page.wait_for_selector("#lgs-match")
        page.outside = outside
        yield page
        browser.close()


def _status(page, contains: str, timeout: float = 30_000) -> str:
    page.wait_for_function("s => document.querySelector('#lgs-status').innerText.includes(s)", arg=contains,
                           timeout=timeout)
    return page.inner_text("#lgs-status")


def _count(page, key: str) -> int:
    return int(page.inner_text(f"#lgs-counts td[data-key={key}]"))


def _check_schema(d: dict, reference: dict) -> None:
    """The JSON of ``lightgluestick match --json``: same keys and version as ``MatchResult.to_json``, and
    consistent (every match's coordinates are the rows it indexes)."""
    from lightgluestick.pipeline import JSON_SCHEMA_VERSION

    assert d["schema_version"] == JSON_SCHEMA_VERSION
    assert set(d) == set(reference) and d["conventions"] == reference["conventions"]
    assert set(d["timings_ms"]) == set(reference["timings_ms"])
    for k in ("image_size0", "image_size1", "num_junctions0", "num_junctions1", "keypoints0", "keypoints1",
              "lines0", "lines1", "point_matches", "line_matches", "point_match_xy", "line_match_xy", "early_exit_layer"):
        assert d[k] == reference[k], k
    pm = np.array(d["point_matches"])[:, :2].astype(int)
    xy = np.array(d["point_match_xy"])
    np.testing.assert_allclose(xy[:, :2], np.array(d["keypoints0"])[pm[:, 0]])
    np.testing.assert_allclose(xy[:, 2:], np.array(d["keypoints1"])[pm[:, 1]])
    assert np.array(d["line_match_xy"]).shape == (len(d["line_matches"]), 4, 2)
    assert (d["image0"], d["image1"]) == (DEMO_PAIR[0].name, DEMO_PAIR[1].name)  # the names, never a server path


def _write_screenshot(page, tmp_path) -> Path:
    from PIL import Image

    raw = tmp_path / "web_full.png"
    page.screenshot(path=str(raw), full_page=True)
    target = REPO / "docs" / "web.png" if os.environ.get("LIGHTGLUESTICK_WRITE_SCREENSHOT") == "1" else tmp_path / "web.png"
    with Image.open(raw) as im:
        im = im.convert("RGB")
        im = im.resize((800, round(im.height * 800 / im.width)), Image.LANCZOS)
        im.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(target, optimize=True)  # a small PNG
    return target


@pytest.mark.slow
def test_the_page_matches_the_example_pair_like_the_pipeline(browser_page, server, tmp_path):
    import threading

    from lightgluestick import Pipeline

    # the same images and options through the API, computed while the page works
    ref_out = {}

    def reference():
        r = Pipeline(device="cpu", **SMALL).match(str(DEMO_PAIR[0]), str(DEMO_PAIR[1]))
        ref_out["result"], ref_out["info"] = r, r.estimate_homography(threshold=2.0, seed=0)[1]

    worker = threading.Thread(target=reference)
    worker.start()
    page = browser_page
    page.click("#lgs-example")
    _status(page, "example pair")
    page.fill("#lgs-max-keypoints input", str(SMALL["max_keypoints"]))
    page.fill("#lgs-max-lines input", str(SMALL["max_lines"]))
    page.fill("#lgs-resize input", str(SMALL["resize"]))
    page.locator("#lgs-resize input").blur()
    page.click("#lgs-match")
    page.wait_for_selector("[role=progressbar], .progress-text", timeout=20_000)  # the progress indicator
    _status(page, "point matches and", timeout=150_000)
    shown = {k: _count(page, k) for k in ("keypoints0", "keypoints1", "lines0", "lines1", "point_matches",
                                          "line_matches", "point_inliers", "line_inliers")}
    timings = page.inner_text("#lgs-timings")
    assert all(stage in timings for stage in ("load", "lines", "features", "matcher", "total"))
    for plot in ("#lgs-point-matches", "#lgs-line-matches", "#lgs-inliers"):
        assert page.locator(f"{plot} img").count() == 1, plot

    worker.join()
    ref, info = ref_out["result"], ref_out["info"]
    assert shown == {"keypoints0": len(ref.keypoints0), "keypoints1": len(ref.keypoints1),
                     "lines0": len(ref.lines0), "lines1": len(ref.lines1),
                     "point_matches": len(ref.point_matches), "line_matches": len(ref.line_matches),
                     "point_inliers": int(np.sum(info["point_inliers"])), "line_inliers": int(np.sum(info["line_inliers"]))}
    assert shown["point_matches"] > 20 and shown["line_matches"] > 5

    with page.expect_download() as download:
        page.click("#lgs-download")
    assert download.value.suggested_filename.endswith(".json")
    saved = tmp_path / download.value.suggested_filename
    download.value.save_as(saved)
    _check_schema(json.loads(saved.read_text()), ref.to_dict())

    shot = _write_screenshot(page, tmp_path)
    assert 10_000 < shot.stat().st_size < 600_000
    assert page.outside == [], page.outside  # no font, script or model from outside


@pytest.mark.slow
def test_the_page_refuses_bad_uploads_in_words_and_keeps_serving(browser_page, server, tmp_path, monkeypatch):
    page = browser_page
    junk = tmp_path / "holiday.jpg"  # named like an image, but not one
    junk.write_bytes(b"GIF89a but not really" * 10)
    page.set_input_files("#lgs-upload0 input[type=file]", str(junk))
    text = _status(page, "Refused")
    assert "Image 1 ('holiday.jpg') is not an image" in text
    assert "Traceback" not in text and str(server.work_dir) not in text and "/tmp" not in text

    from lightgluestick import io

    monkeypatch.setattr(io, "MAX_DECODE_PIXELS", 10_000)  # the server runs in this process
    big = tmp_path / "big.jpg"
    shutil.copy(DEMO_PAIR[1], big)
    page.set_input_files("#lgs-upload1 input[type=file]", str(big))
    text = _status(page, "too large")
    assert "Image 2 ('big.jpg') is too large" in text and str(server.work_dir) not in text
    monkeypatch.undo()

    # a match without both images says what is missing
    page.click("#lgs-match")
    assert "add image 1 and image 2" in _status(page, "Cannot match")
    # still serving: the example pair loads, the page answers
    page.click("#lgs-example")
    _status(page, "example pair")
    assert urllib.request.urlopen(server.url, timeout=10).status == 200
    assert page.outside == [], page.outside


def test_the_temporary_folder_is_removed_when_the_server_stops(server):
    work = Path(server.work_dir)
    assert work.is_dir() and any(work.rglob("*.png"))  # previews and results lived there
    server.close()
    assert not work.exists()
    with pytest.raises(OSError):
        urllib.request.urlopen(server.url, timeout=5)
