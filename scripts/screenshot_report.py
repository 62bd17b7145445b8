"""A screenshot of a leaderboard's HTML report, taken by the system Chromium (headless, through selenium and the
system chromedriver: nothing is downloaded).

    python scripts/screenshot_report.py RESULTS_DIR/leaderboard.html docs/results/leaderboard-report.png \
        [--section MdaDense-v0-clutter_density-0.1-episode_steps-200] [--width 1500] [--height 900]

The window is ``--width`` x ``--height`` pixels, scrolled to the section with that id (each env and sweep value's
section has one: the env's short name and its parameters) or at the top; the console's errors, if any, are printed
and make the exit status 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("page", type=Path)
    p.add_argument("png", type=Path)
    p.add_argument("--width", type=int, default=1500)
    p.add_argument("--height", type=int, default=900)
    p.add_argument("--section", default=None, help="the id of the section to scroll to")
    p.add_argument("--chromium", default="/usr/bin/chromium")
    p.add_argument("--chromedriver", default="/usr/bin/chromedriver")
    args = p.parse_args(argv)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = args.chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                f"--window-size={args.width},{args.height}"):
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(args.chromedriver), options=opts)
    try:
        driver.get(args.page.resolve().as_uri())
        if args.section:
            found = driver.execute_script("var s = document.getElementById(arguments[0]); "
                                          "if (s) { s.scrollIntoView(); } return !!s;", args.section)
            if not found:
                print(f"no section {args.section!r} in {args.page}", file=sys.stderr)
                return 2
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        args.png.parent.mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(str(args.png))
    finally:
        driver.quit()
    for e in errors:
        print(f"console error: {e['message']}", file=sys.stderr)
    print(f"wrote {args.png}")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
