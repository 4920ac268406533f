"""The built documentation renders: a headless Chromium opens pages and checks them.

    python .ci/docs_check.py [--html docs/_build/html] [--browser chromium]

After ``python -m sphinx -n -W --keep-going -b html docs/source docs/_build/html``:

1. the built pages hold what the code defines (no browser needed): every public top-level
   name in the API reference, every command in the CLI reference, every parameter of
   ``hybrid_inverter.model.params.PARAMETERS`` with its default in the parameter table;
2. Debian's Chromium, headless, opens the index and one tutorial and checks that each
   renders: its title and main heading are there, it has figures, and every ``<img>``
   loaded with a natural width > 0.

The browser is driven through the Chrome DevTools protocol over a pipe
(``--remote-debugging-pipe``: JSON messages ended by NUL on file descriptors 3 and 4), so no
driver or Python package is needed beyond the standard library.  Without Chromium the check
fails (exit 1), it never skips.  Exit status 0 when every check passes.
"""

from __future__ import annotations

import argparse
import html
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: The pages the browser opens (relative to the build), and a word each title must hold.
PAGES = [("index.html", "hybrid_inverter"),
         ("tutorials/stability_maps.html", "stability maps")]

#: Chromium's flags for a check that reaches nothing outside the machine.
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-extensions", "--mute-audio", "--hide-scrollbars",
         "--window-size=1280,2000"]

#: What the page reports, evaluated in it once it has loaded: every image made eager and
#: waited for (loaded or failed, 20 s at most), then the title, the main heading, the images.
REPORT_JS = r"""
(async () => {
  const imgs = Array.from(document.images);
  for (const i of imgs) { i.loading = "eager"; }
  const done = imgs.map(i => i.complete ? Promise.resolve() :
      new Promise(r => { i.addEventListener("load", r); i.addEventListener("error", r); }));
  await Promise.race([Promise.all(done), new Promise(r => setTimeout(r, 20000))]);
  const h1 = document.querySelector("main h1, article h1, h1");
  return JSON.stringify({
    title: document.title,
    h1: h1 ? h1.textContent.replace(/[\s\u00b6#]+$/, "").trim() : null,
    images: imgs.map(i => ({src: i.getAttribute("src"), complete: i.complete,
                            width: i.naturalWidth, height: i.naturalHeight})),
  });
})()
"""


class Browser:
    """A headless Chromium spoken to through the DevTools protocol on a pipe."""

    def __init__(self, binary: str):
        self.profile = tempfile.mkdtemp(prefix="hybrid-inverter-chromium-")
        to_child, self._to_browser = os.pipe()      # we write, Chromium reads fd 3
        self._from_browser, from_child = os.pipe()  # Chromium writes fd 4, we read

        def fds():  # in the child: the pipe ends as fds 3 and 4, open across exec
            high = os.dup(to_child), os.dup(from_child)  # (either may already be 3 or 4)
            os.dup2(high[0], 3)
            os.dup2(high[1], 4)
            os.set_inheritable(3, True)
            os.set_inheritable(4, True)

        self.proc = subprocess.Popen(
            [binary, *FLAGS, f"--user-data-dir={self.profile}", "--remote-debugging-pipe",
             "about:blank"], preexec_fn=fds, close_fds=False,
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        os.close(to_child)
        os.close(from_child)
        self._buffer = b""
        self._next = 0

    def send(self, method: str, params: dict | None = None, session: str | None = None,
             timeout: float = 60.0) -> dict:
        """Send one command and wait for its answer (events on the way are kept)."""
        self._next += 1
        message = {"id": self._next, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        while True:
            reply = self.receive(timeout)
            if reply.get("id") == self._next:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def receive(self, timeout: float) -> dict:
        """The next message from the browser."""
        deadline = time.monotonic() + timeout
        while b"\0" not in self._buffer:
            if time.monotonic() > deadline:
                raise TimeoutError("no answer from Chromium")
            chunk = os.read(self._from_browser, 1 << 16)
            if not chunk:
                err = self.proc.stderr.read().decode(errors="replace")[-2000:]
                raise RuntimeError(f"Chromium closed the pipe: {err}")
            self._buffer += chunk
        raw, self._buffer = self._buffer.split(b"\0", 1)
        message = json.loads(raw)
        self.events.append(message) if "method" in message else None
        return message

    events: list = []

    def wait_event(self, name: str, session: str, timeout: float = 60.0) -> dict:
        """Wait for an event of this session (one already received counts)."""
        deadline = time.monotonic() + timeout
        while True:
            for event in self.events:
                if event.get("method") == name and event.get("sessionId") == session:
                    self.events.remove(event)
                    return event
            self.receive(max(0.1, deadline - time.monotonic()))

    def open(self, url: str) -> dict:
        """Load a page in a new tab and return what REPORT_JS reports of it."""
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.send("Target.attachToTarget",
                            {"targetId": target, "flatten": True})["sessionId"]
        self.send("Page.enable", session=session)
        self.send("Page.navigate", {"url": url}, session=session)
        self.wait_event("Page.loadEventFired", session)
        result = self.send("Runtime.evaluate", {"expression": REPORT_JS, "awaitPromise": True,
                                                "returnByValue": True}, session=session)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{url}: {result['exceptionDetails']}")
        self.send("Target.closeTarget", {"targetId": target})
        return json.loads(result["result"]["value"])

    def close(self) -> None:
        try:
            self.send("Browser.close", timeout=10)
        except Exception:  # noqa: BLE001  (already gone: nothing to close)
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        shutil.rmtree(self.profile, ignore_errors=True)


def check_render(report: dict, page: str, word: str) -> list[str]:
    """What is wrong with one rendered page (nothing: [])."""
    problems = []
    if word.lower() not in (report["title"] or "").lower():
        problems.append(f"{page}: title {report['title']!r} does not name {word!r}")
    if not report["h1"]:
        problems.append(f"{page}: no main heading (h1)")
    if not report["images"]:
        problems.append(f"{page}: no figure")
    for img in report["images"]:
        if not img["complete"] or img["width"] <= 0:
            problems.append(f"{page}: image {img['src']} did not load "
                            f"(natural width {img['width']})")
    return problems


def text_of(path: Path) -> str:
    """A built page's text, tags removed (for the content checks)."""
    page = path.read_text(encoding="utf-8")
    return html.unescape(re.sub(r"<[^>]+>", " ", page))


def check_content(build: Path) -> list[str]:
    """The built references hold what the code defines (nothing wrong: [])."""
    sys.path[:0] = [str(ROOT), str(ROOT / "docs" / "source" / "_ext")]
    import hi_cli
    import hi_tables

    problems = []
    api = text_of(build / "reference" / "toplevel.html")
    for name, where in hi_tables.toplevel_names():
        if name not in api:
            problems.append(f"reference/toplevel.html: {name} missing")
        obj_page = build / "reference" / "generated" / f"{where.rsplit('.', 1)[0]}.html"
        if not obj_page.is_file() or f'id="{where}"' not in obj_page.read_text("utf-8"):
            problems.append(f"{name}: not documented as {where} ({obj_page.name})")
    cli = (build / "reference" / "cli.html").read_text("utf-8")
    for command in hi_cli.commands():  # sphinx-argparse: a section per command
        if f'id="hybrid-inverter-{command}"' not in cli:
            problems.append(f"reference/cli.html: command {command} missing")
    table = (build / "reference" / "parameters.html").read_text("utf-8")
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", table, flags=re.S)
    cells = [[html.unescape(re.sub(r"<[^>]+>", "", c)).strip()
              for c in re.findall(r"<t[dh][^>]*>(.*?)</t[dh]>", r, flags=re.S)] for r in rows]
    shown = {c[0]: c for c in cells if c}
    for row in hi_tables.parameter_rows():
        got = shown.get(row["name"])
        if got is None:
            problems.append(f"reference/parameters.html: {row['name']} missing")
        elif got[1] != row["default"] or got[2] != row["unit"]:
            problems.append(f"reference/parameters.html: {row['name']} shows default "
                            f"{got[1]!r} unit {got[2]!r}, the code {row['default']!r} "
                            f"{row['unit']!r}")
    return problems


def find_browser(given: str | None) -> str | None:
    for name in [given, os.environ.get("HYBRID_INVERTER_CHROMIUM"), "chromium",
                 "chromium-browser", "google-chrome"]:
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--html", type=Path, default=ROOT / "docs" / "_build" / "html",
                        help="the built site (default docs/_build/html)")
    parser.add_argument("--browser", help="Chromium's executable (default: chromium)")
    args = parser.parse_args(argv)
    if not (args.html / "index.html").is_file():
        print(f"docs check: no built site in {args.html} (build it first: python -m "
              "sphinx -n -W --keep-going -b html docs/source docs/_build/html)",
              file=sys.stderr)
        return 1
    problems = check_content(args.html)
    binary = find_browser(args.browser)
    if binary is None:
        print("docs check: FAILED: Chromium is not installed, so the pages' rendering was "
              "not checked (Debian: apt-get install chromium)", file=sys.stderr)
        return 1
    browser = Browser(binary)
    try:
        version = browser.send("Browser.getVersion")["product"]
        for page, word in PAGES:
            report = browser.open((args.html / page).resolve().as_uri())
            found = check_render(report, page, word)
            problems += found
            print(f"{page}: title {report['title']!r}, heading {report['h1']!r}, "
                  f"{len(report['images'])} images, all loaded: {not found}")
    finally:
        browser.close()
    for problem in problems:
        print(f"docs check: {problem}", file=sys.stderr)
    print(f"docs check ({version}): {'FAILED' if problems else 'passed'}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
