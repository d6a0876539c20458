"""A real browser for the report's tests: Debian's chromium, installed by the suite itself where missing.

Playwright's own browser download reaches outside the package registries and fails on CI; the
Debian package does not.  As root (CI) a missing ``/usr/bin/chromium`` is installed with
``apt-get``; otherwise the browser tests skip with the reason.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")


def ensure_chromium() -> tuple[Path | None, str]:
    """The browser's path, or None with the reason it is missing."""
    if CHROMIUM.exists():
        return CHROMIUM, ""
    if shutil.which("apt-get") is None:
        return None, f"{CHROMIUM} is missing and this machine has no apt-get to install it"
    if os.geteuid() != 0:
        return None, f"{CHROMIUM} is missing; install it as root: apt-get install -y chromium"
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    for cmd in (["apt-get", "update"], ["apt-get", "install", "-y", "--no-install-recommends", "chromium"]):
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1200)
        if done.returncode != 0:
            return None, f"{' '.join(cmd)} failed: {done.stderr.strip()[-300:]}"
    return (CHROMIUM, "") if CHROMIUM.exists() else (None, f"apt-get installed chromium but {CHROMIUM} is missing")
