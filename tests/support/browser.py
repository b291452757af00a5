"""The course's web pages in a real headless Chromium: the browser tests (``tests/test_browser.py``)
and the explorer benchmark (``benchmarks/explorer_latency.py``) drive them through this module
(repository tooling, imported as ``tests.support.browser``; not part of the installed package).

* :func:`browser_missing` says why no browser can run (no Selenium, no Chromium or no
  chromedriver), with the command that installs it; :func:`chrome` starts one through Selenium,
  using Debian's ``chromium`` and ``chromium-driver`` (or the binaries named by ``DGL_CHROMIUM`` /
  ``DGL_CHROMEDRIVER``), never a browser downloaded by a driver manager;
* :class:`Served` serves a folder with ``python -m http.server`` and :class:`ExplorerServer` runs
  ``python -m diffgesture_lite explore``, each on a free port of 127.0.0.1, as context managers;
* :class:`ExplorerPage` is the explorer app as a user sees it: it sets a control the way a click
  or a keystroke does, uploads a file through the page's file input, and waits for the page's
  answer (the summary, the metrics table and the figures), timing it.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["INSTALL_HINT", "find_chromium", "browser_missing", "chrome", "free_port", "Served",
           "ExplorerServer", "PageState", "ExplorerPage"]

INSTALL_HINT = ("install Debian's Chromium and its driver: sudo apt-get install chromium chromium-driver "
                "(and Selenium: pip install -e \".[site]\")")
_BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_chromium() -> tuple[str | None, str | None]:
    """(browser, chromedriver) paths: ``DGL_CHROMIUM`` / ``DGL_CHROMEDRIVER``, else the first found
    on PATH (Debian: /usr/bin/chromium and /usr/bin/chromedriver)."""
    named = os.environ.get("DGL_CHROMIUM")
    browser = shutil.which(named) if named else next(filter(None, map(shutil.which, _BROWSERS)), None)
    driver = shutil.which(os.environ.get("DGL_CHROMEDRIVER") or "chromedriver")
    return browser, driver


def browser_missing() -> str | None:
    """None if a headless Chromium can be driven here, else why not and how to install it."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return f"Selenium is not installed; {INSTALL_HINT}"
    browser, driver = find_chromium()
    if browser is None:
        return f"no Chromium found (chromium, chromium-browser or google-chrome on PATH); {INSTALL_HINT}"
    if driver is None:
        return f"no chromedriver found on PATH; {INSTALL_HINT}"
    return None


def chrome(width: int = 1280, height: int = 1600, wait_for_load: bool = True):
    """A headless Chromium driven by Selenium. ``wait_for_load=False`` makes ``get`` return at
    once (Voila streams its page while the kernel runs the notebook; wait for elements instead)."""
    why = browser_missing()
    if why:
        raise RuntimeError(why)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    browser, driver = find_chromium()
    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                f"--window-size={width},{height}", "--hide-scrollbars", "--mute-audio"):
        opts.add_argument(arg)
    opts.page_load_strategy = "normal" if wait_for_load else "none"
    d = webdriver.Chrome(service=Service(executable_path=driver), options=opts)
    d.set_page_load_timeout(120)
    return d


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, proc: subprocess.Popen, timeout: float, log: Path) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{proc.args[2:]} exited with status {proc.returncode}:\n{log.read_text()[-3000:]}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.25)
    raise TimeoutError(f"nothing listened on 127.0.0.1:{port} after {timeout:.0f} s:\n{log.read_text()[-3000:]}")


class _Process:
    """A server subprocess in its own process group, its output in a log file, stopped on exit."""

    def __init__(self, cmd: list[str], port: int, timeout: float, env: dict | None = None, cwd=None):
        self.cmd, self.port, self.timeout = cmd, port, timeout
        self.env = dict(os.environ, **(env or {}))
        self.cwd = cwd
        self.proc: subprocess.Popen | None = None
        self.log_path: Path | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path else ""

    def __enter__(self):
        fd, name = tempfile.mkstemp(prefix="diffgesture_server_", suffix=".log")
        self.log_path = Path(name)
        with os.fdopen(fd, "w") as f:
            self.proc = subprocess.Popen(self.cmd, stdout=f, stderr=subprocess.STDOUT, env=self.env,
                                         cwd=self.cwd, start_new_session=True)
        try:
            _wait_port(self.port, self.proc, self.timeout, self.log_path)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc):
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, 15)                  # the server and the kernels it started
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, 9)
                self.proc.wait()
        return False


class Served(_Process):
    """``python -m http.server`` on 127.0.0.1 serving ``folder``."""

    def __init__(self, folder: str | Path, port: int | None = None, timeout: float = 30):
        port = port or free_port()
        super().__init__([sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1",
                          "--directory", str(folder)], port, timeout)


class ExplorerServer(_Process):
    """``python -m diffgesture_lite explore`` on 127.0.0.1 (one kernel per page, one thread each).

    Voila preheats a kernel for the next page (it starts one and runs the notebook before anyone
    asks) and preheats another a second after a page takes it; :meth:`wait_for_kernels` waits
    until that is done.
    """

    POOL_FILLED = "is filled with"          # Voila's log line once its pool's kernels have started

    def __init__(self, port: int | None = None, timeout: float = 180, cwd=None):
        port = port or free_port()
        super().__init__([sys.executable, "-m", "diffgesture_lite", "explore", "--port", str(port)], port,
                         timeout, env={"OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}, cwd=cwd)

    def pools_filled(self) -> int:
        """How many times Voila has started the kernels of its pool so far (its log says so)."""
        return self.log().count(self.POOL_FILLED)

    def kernel_cpu_seconds(self) -> dict[int, float]:
        """CPU seconds used so far by each kernel of the server (its child processes; Linux /proc)."""
        tick = os.sysconf("SC_CLK_TCK")
        out = {}
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:                        # the process ended meanwhile
                continue
            if int(fields[1]) == self.proc.pid:    # ppid; utime and stime follow at 11 and 12
                out[int(stat.parent.name)] = (int(fields[11]) + int(fields[12])) / tick
        return out

    def wait_for_kernels(self, filled: int = 1, timeout: float | None = None, quiet: float = 1.5) -> float:
        """Wait until Voila has started its pool's kernels ``filled`` times (1: the first page's; n + 1:
        the one that replaces the n-th page's too) and every kernel has been idle for ``quiet``
        seconds (a preheated kernel has run the notebook); returns the seconds waited."""
        t = time.monotonic()
        deadline = t + (timeout or self.timeout)
        last, still_since = None, None
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the explorer server exited with status {self.proc.returncode}:\n"
                                   f"{self.log()[-3000:]}")
            now = time.monotonic()
            if now > deadline:
                raise TimeoutError(f"the explorer's kernels were not all started ({self.pools_filled()} of {filled} "
                                   f"pool fills) and idle after {timeout or self.timeout:.0f} s:\n{self.log()[-3000:]}")
            cpu = self.kernel_cpu_seconds()
            busy = self.pools_filled() < filled or not cpu or last is None or set(cpu) != set(last) or \
                any(cpu[k] - last[k] > 0.05 * quiet for k in cpu)
            if busy:
                still_since = None
            elif still_since is None:
                still_since = now
            elif now - still_since >= quiet:
                return now - t
            last = cpu
            time.sleep(quiet / 3)


# ----------------------------------------------------------------------------------------------
# the explorer page
# ----------------------------------------------------------------------------------------------

_STATE_JS = """
const out = document.querySelector('.widget-interact .widget-output') || document.querySelector('.widget-output');
if (!out) return null;
const text = out.innerText || '';
const rows = [...out.querySelectorAll('table tr')].slice(1).map(tr => [...tr.children].map(td => td.innerText.trim()));
const imgs = [...out.querySelectorAll('img')].map(i => ({src: i.currentSrc || i.src, w: i.naturalWidth,
                                                          h: i.getBoundingClientRect().height}));
const bold = out.querySelector('b');
return {text: text, rows: rows, images: imgs, label: bold ? bold.innerText : '',
        animation: !!out.querySelector('.animation'), body: document.body.innerText};
"""


_FILE_CHOOSER_JS = """
if (!window._dglChooser) {
  window._dglChooser = true;
  const click = HTMLInputElement.prototype.click;
  HTMLInputElement.prototype.click = function () {
    if (this.type !== 'file') return click.call(this);
    this.id = 'dgl-file-chooser';
    document.body.appendChild(this);
  };
}
"""


@dataclass(frozen=True)
class PageState:
    """What the explorer's output area shows: its text, the metrics rows (name, BC, motion beats,
    acceleration, jerk), its images (src, natural width, rendered height) and whether the
    skeleton animation is there; ``body`` is the whole page's text (error messages included)."""

    text: str
    rows: tuple
    images: tuple
    label: str
    animation: bool
    body: str

    @property
    def metrics(self) -> dict:
        return {r[0]: tuple(r[1:]) for r in self.rows if r}

    @property
    def figures(self) -> tuple:
        """The sources of the output's PNG figures (still frames and the sigma_a1 curve)."""
        return tuple(i["src"] for i in self.images if i["src"].startswith("data:image/png"))


class ExplorerPage:
    """The explorer app open in ``driver`` at ``url``: controls by their label, answers timed."""

    def __init__(self, driver, url: str, timeout: float = 240):
        self.d, self.url, self.timeout = driver, url, timeout

    def open(self, animation: bool = True) -> float:
        """Load the page and wait for the whole first answer (metrics, still frames and curve, and
        the animation unless ``animation=False``); returns the seconds it took."""
        t = time.perf_counter()
        self.d.get(self.url)
        self.wait(lambda s: s.rows and len(s.figures) >= 2 and (s.animation or not animation),
                  "the first answer of the explorer")
        return time.perf_counter() - t

    def state(self) -> PageState | None:
        raw = self.d.execute_script(_STATE_JS)
        if raw is None:
            return None
        return PageState(raw["text"], tuple(tuple(r) for r in raw["rows"]), tuple(raw["images"]), raw["label"],
                         raw["animation"], raw["body"])

    def wait(self, ok, what: str, timeout: float | None = None, poll: float = 0.05) -> PageState:
        """Poll the page until ``ok(state)``; a TimeoutError names ``what`` and shows the page text."""
        deadline = time.perf_counter() + (timeout or self.timeout)
        s = None
        while time.perf_counter() < deadline:
            try:
                s = self.state()
            except Exception:        # the page is still streaming from Voila
                s = None
            if s is not None and ok(s):
                return s
            time.sleep(poll)
        raise TimeoutError(f"waited {timeout or self.timeout:.0f} s for {what}; the page shows:\n"
                           f"{(s.body if s else '(no output area)')[-2000:]}")

    # -------------------------------------------------------------------------- controls

    def _control(self, label: str, css: str):
        from selenium.webdriver.common.by import By

        xp = (f"//div[contains(concat(' ', @class, ' '), ' widget-inline-hbox ')]"
              f"[./label[normalize-space()='{label}']]")
        return self.d.find_element(By.XPATH, xp).find_element(By.CSS_SELECTOR, css)

    def select(self, label: str, value: str) -> None:
        """Choose ``value`` in the dropdown labelled ``label`` (as a click in the list does)."""
        from selenium.webdriver.support.ui import Select

        Select(self._control(label, "select")).select_by_visible_text(value)

    def type_into_slider(self, label: str, value) -> None:
        """Type ``value`` into the readout of the slider labelled ``label`` and press Enter."""
        from selenium.webdriver.common.keys import Keys

        readout = self._control(label, ".widget-readout")
        readout.click()
        readout.send_keys(Keys.CONTROL, "a")
        readout.send_keys(str(value), Keys.ENTER)

    def type_into_text(self, label: str, value) -> None:
        """Replace the text of the box labelled ``label`` with ``value`` and press Enter."""
        from selenium.webdriver.common.keys import Keys

        box = self._control(label, "input")
        box.send_keys(Keys.CONTROL, "a")
        box.send_keys(str(value), Keys.ENTER)

    def toggle(self, label: str, button: str) -> None:
        """Click the button ``button`` of the toggle buttons labelled ``label``."""
        from selenium.webdriver.common.by import By

        xp = (f"//div[contains(concat(' ', @class, ' '), ' widget-toggle-buttons ')]"
              f"[./label[normalize-space()='{label}']]//button[normalize-space()='{button}']")
        self.d.find_element(By.XPATH, xp).click()

    def upload(self, path: str | Path) -> None:
        """Click the upload button and give ``path`` to the file input it opens, as the operating
        system's file chooser does. The widget keeps its ``<input type=file>`` outside the page
        and calls its ``click()``; here that call puts the input into the page instead of opening
        the chooser, so that Selenium can set its file: the widget's own code reads and sends it."""
        from selenium.webdriver.common.by import By

        self.d.execute_script(_FILE_CHOOSER_JS)
        self.d.find_element(By.CSS_SELECTOR, "button.widget-upload").click()
        field = self.d.find_element(By.ID, "dgl-file-chooser")
        field.send_keys(str(Path(path).resolve()))

    def change(self, act, ok, what: str) -> tuple[PageState, dict]:
        """Do ``act()`` and wait for the answer: the output's text (summary and metrics) changed and
        ``ok(state)``, then its figures, then the animation. Returns the state and the seconds from
        the action to the metrics, to the figures and to the animation (None where not shown)."""
        before = self.state()
        t = time.perf_counter()
        act()
        s = self.wait(lambda s: s.text != before.text and s.rows and ok(s), what)
        t_metrics = time.perf_counter() - t
        s = self.wait(lambda s: len(s.figures) >= 2 and s.figures != before.figures, f"{what}: its figures")
        t_figures = time.perf_counter() - t
        t_anim = None
        if before.animation:
            s = self.wait(lambda s: s.animation, f"{what}: its animation")
            t_anim = time.perf_counter() - t
        return s, {"metrics_s": t_metrics, "figures_s": t_figures, "animation_s": t_anim}

    def close(self) -> None:
        """Leave the page (Voila shuts its kernel down when the page unloads), then quit."""
        try:
            self.d.get("about:blank")
            time.sleep(0.5)
        finally:
            self.d.quit()

    def screenshot(self, path: str | Path) -> Path:
        """A screenshot of the whole page (the window grown to the page's height)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        w = self.d.get_window_size()["width"]
        h = self.d.execute_script(   # the tallest scrolling box: Voila's page scrolls inside one
            "return Math.max(...[...document.querySelectorAll('*')].map(e => e.scrollHeight))")
        self.d.set_window_size(w, min(max(h + 600, 800), 8000))
        self.d.save_screenshot(str(path))
        return path
