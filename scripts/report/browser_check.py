#!/usr/bin/env python3
"""The HTML report in a real headless browser (Chromium through Selenium).

Builds a small report (two tiny evaluations of fold-aligned, `oracle-replay` and `random`, then
`clothcorr report`, and one `eval --html` page), opens each page in headless Chromium and checks
that it loads with no console errors and fetches nothing, that every picture decodes
(`naturalWidth > 0`), that there is a row per case and both plots, and that clicking a column's
header sorts the rows by it (and a second click reverses). Keeps out/report/screenshot.png.

Installs what is missing: Chromium and its driver from the Debian packages (`apt-get`, as root),
Selenium into the virtual environment .venv/report-check. Where it cannot, it fails: a check
that did not run does not pass.

    python3 scripts/report/browser_check.py        # from the repository root; about 30 s warm

Environment: CLOTHCORR_BIN (default: $CARGO_TARGET_DIR or target, then release/clothcorr, built
with `cargo build --release` first), CLOTHCORR_DATA (the suites' folder, default data/suites).
"""

import os
import shutil
import subprocess
import sys
import time

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
OUT = os.path.join(ROOT, "out", "report")
VENV = os.path.join(ROOT, ".venv", "report-check")
CASES = 3
HORIZON = 2


def fail(message):
    print(f"browser check FAILED: {message}", file=sys.stderr)
    sys.exit(1)


def run(cmd, **kw):
    print("+", " ".join(cmd), flush=True)
    result = subprocess.run(cmd, cwd=ROOT, **kw)
    if result.returncode != 0:
        fail(f"`{' '.join(cmd)}` exited with {result.returncode}")


def apt_install(*packages):
    """Installs Debian `packages`, or fails saying what to install."""
    if shutil.which("apt-get") is None or os.geteuid() != 0:
        fail(f"{' and '.join(packages)} missing and cannot be installed here (needs apt-get as "
             f"root): install the Debian packages {' '.join(packages)}")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    run(["apt-get", "update", "-qq"], env=env)
    run(["apt-get", "install", "-y", "-qq", *packages], env=env)


def ensure_selenium():
    """Selenium importable: else installed into VENV and this script rerun under it."""
    try:
        import selenium  # noqa: F401
        return
    except ImportError:
        pass
    python = os.path.join(VENV, "bin", "python")
    if os.path.abspath(sys.executable) == os.path.abspath(python):
        fail(f"selenium is still missing in {VENV} after installing it")
    if not os.path.exists(python):
        made = subprocess.run([sys.executable, "-m", "venv", VENV], cwd=ROOT)
        if made.returncode != 0:
            # Debian's Python makes virtual environments only with python3-venv.
            shutil.rmtree(VENV, ignore_errors=True)
            apt_install("python3-venv")
            run([sys.executable, "-m", "venv", VENV])
    has = subprocess.run([python, "-c", "import selenium"], capture_output=True).returncode == 0
    if not has:
        run([python, "-m", "pip", "install", "-q", "selenium"])
    os.execv(python, [python, os.path.abspath(__file__)] + sys.argv[1:])


def ensure_chromium():
    """Chromium and chromedriver on PATH, installed with apt-get where they are not."""
    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        apt_install("chromium", "chromium-driver")
    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        fail("apt-get installed chromium and chromium-driver, but they are not on PATH")


def binary():
    if os.environ.get("CLOTHCORR_BIN"):
        return os.environ["CLOTHCORR_BIN"]
    run(["cargo", "build", "--release", "-q"])
    target = os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target"))
    return os.path.join(target, "release", "clothcorr")


def build_pages(clothcorr):
    os.makedirs(OUT, exist_ok=True)
    data = os.environ.get("CLOTHCORR_DATA", "data/suites")
    # Relative to the repository root (the commands' folder): the page names its results so.
    out = os.path.relpath(OUT, ROOT)
    common = ["--suite", "fold-aligned", "--cases", str(CASES), "--horizon", str(HORIZON),
              "--data", data, "--no-picture"]
    oracle, rand = os.path.join(out, "oracle-replay.json"), os.path.join(out, "random.json")
    run([clothcorr, "eval", "--policy", "oracle-replay", "--json", oracle] + common)
    run([clothcorr, "eval", "--policy", "random", "--seed", "1", "--json", rand,
         "--html", os.path.join(out, "eval.html")] + common)
    report = os.path.join(out, "report.html")
    run([clothcorr, "report", oracle, rand, "--out", report, "--data", data])
    return os.path.join(ROOT, report), os.path.join(OUT, "eval.html")


def driver():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for arg in ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1400,1600", "--hide-scrollbars"]:
        options.add_argument(arg)
    options.binary_location = shutil.which("chromium")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)


def column(browser, key):
    """The `data-v` of column `key` of the case table, in the rows' order."""
    return browser.execute_script(
        """const th = document.querySelector(`#cases th[data-key="${arguments[0]}"]`);
           const col = Array.prototype.indexOf.call(th.parentNode.children, th);
           return Array.from(document.querySelectorAll('#cases tbody tr'))
                       .map(r => r.cells[col].getAttribute('data-v'));""", key)


def load(browser, page, rows):
    """Opens `page` and checks what every page must hold; returns nothing, fails loudly."""
    from selenium.webdriver.support.ui import WebDriverWait

    browser.get("file://" + page)
    WebDriverWait(browser, 30).until(
        lambda b: b.execute_script("return document.readyState") == "complete")
    name = os.path.basename(page)
    errors = [e for e in browser.get_log("browser") if e.get("level") in ("SEVERE", "ERROR")]
    if errors:
        fail(f"{name}: console errors: {errors}")
    images = browser.execute_script(
        "return Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth, "
        "i.src.slice(0, 22)]);")
    if len(images) != 4 * rows:
        fail(f"{name}: {len(images)} pictures, expected 4 per case ({4 * rows})")
    broken = [i for i in images if not (i[1] and i[2] > 0)]
    if broken:
        fail(f"{name}: pictures that do not decode: {broken}")
    if any(not src.startswith("data:image/") for _, _, _, src in images):
        fail(f"{name}: a picture that is not a data URI")
    fetched = browser.execute_script(
        "return performance.getEntriesByType('resource').map(e => e.name)"
        ".filter(n => !n.startsWith('data:'));")
    if fetched:
        fail(f"{name}: the page fetched {fetched}")
    n_rows = browser.execute_script("return document.querySelectorAll('#cases tbody tr').length")
    if n_rows != rows:
        fail(f"{name}: {n_rows} case rows, expected {rows}")
    for plot in ["distance-plot", "ni-plot"]:
        dots = browser.execute_script(
            f"return document.querySelectorAll('#{plot} circle').length")
        if not dots:
            fail(f"{name}: the plot #{plot} is missing or empty")
    print(f"{name}: loads with no console errors, {len(images)} pictures decode, {n_rows} rows, "
          "both plots drawn, nothing fetched")


def check_sorting(browser):
    from selenium.webdriver.common.by import By

    def click(key):
        browser.find_element(By.CSS_SELECTOR, f'#cases th[data-key="{key}"]').click()

    for key in ["particle_distance_mm", "ni", "sim_ms"]:
        click(key)
        up = [float(v) for v in column(browser, key)]
        if up != sorted(up):
            fail(f"clicking {key} did not sort the rows ascending: {up}")
        click(key)
        down = [float(v) for v in column(browser, key)]
        if down != sorted(up, reverse=True):
            fail(f"a second click on {key} did not reverse the order: {down}")
    click("id")
    ids = column(browser, "id")
    if ids != sorted(ids):
        fail(f"clicking the case header did not sort the ids: {ids}")
    distances = [float(v) for v in column(browser, "particle_distance_mm")]
    if len(set(distances)) < 2:
        fail("the report's distances are all equal, so sorting by them proves nothing")
    print("sorting: distance, NI and sim time ascending then descending, case ids ascending")


def main():
    start = time.monotonic()
    ensure_selenium()
    ensure_chromium()
    t = time.monotonic()
    clothcorr = binary()
    t_build = time.monotonic() - t
    t = time.monotonic()
    report, eval_page = build_pages(clothcorr)
    t_pages = time.monotonic() - t
    t = time.monotonic()
    browser = driver()
    try:
        load(browser, eval_page, CASES)
        load(browser, report, 2 * CASES)
        check_sorting(browser)
        # Back to the page's order for the picture, the whole page in it.
        browser.get("file://" + report)
        height = browser.execute_script("return document.documentElement.scrollHeight")
        browser.set_window_size(1400, min(int(height) + 40, 16000))
        shot = os.path.join(OUT, "screenshot.png")
        if not browser.save_screenshot(shot):
            fail("could not save the screenshot")
        print(f"wrote {os.path.relpath(shot, ROOT)}")
    finally:
        browser.quit()
    print(f"browser check passed in {time.monotonic() - start:.1f} s (build {t_build:.1f} s, "
          f"evaluations and pages {t_pages:.1f} s, browser {time.monotonic() - t:.1f} s)")


if __name__ == "__main__":
    main()
