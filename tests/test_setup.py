"""`scripts/setup` as a new user runs it: from a clean clone, on the machine's own python3 (a
Debian or Raspberry Pi OS python3 is externally managed: pip may not install into it), with a
PATH of the system's directories only (no Python of a developer's own, such as pyenv's) and an
empty home; then `quadarm --version` from the .venv it made.

It runs the whole setup, so it takes a while (uv installs from the shared cache: seconds when
the cache is warm). It skips only where the machine has no python3 in its system directories,
and never under CI=true."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SYSTEM_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
# the machine's network settings (proxies, the certificates it trusts) are the network's, not a
# Python's: they pass through, as they would for any user of this machine
NETWORK = ("http_proxy", "https_proxy", "no_proxy", "HTTP_PROXY", "HTTPS_PROXY", "NO_PROXY",
           "SSL_CERT_FILE", "SSL_CERT_DIR", "PIP_CERT", "REQUESTS_CA_BUNDLE", "NODE_EXTRA_CA_CERTS")


def _caches() -> dict[str, str]:
    """The downloads caches of the user running the tests, shared with the clean clone's setup
    (uv's is made for concurrent use) so that nothing already fetched is fetched again."""
    home = Path.home()
    xdg = Path(os.environ.get("XDG_CACHE_HOME", home / ".cache"))
    return {"UV_CACHE_DIR": os.environ.get("UV_CACHE_DIR", str(xdg / "uv")),
            "PIP_CACHE_DIR": os.environ.get("PIP_CACHE_DIR", str(xdg / "pip")),
            "npm_config_cache": os.environ.get("npm_config_cache", str(home / ".npm"))}


def _clean_clone(dest: Path) -> Path:
    """A git clone of this repository, with the work tree's uncommitted changes to tracked
    files applied: the setup under test is the one in this work tree."""
    subprocess.run(["git", "clone", "--quiet", str(ROOT), str(dest)], check=True, timeout=300)
    diff = subprocess.run(["git", "-C", str(ROOT), "diff", "--binary", "HEAD"], check=True, capture_output=True,
                          timeout=60).stdout
    if diff:
        subprocess.run(["git", "-C", str(dest), "apply", "--binary", "-"], input=diff, check=True, timeout=60)
    return dest


def _venv_state() -> tuple | None:
    cfg = ROOT / ".venv" / "pyvenv.cfg"
    if not cfg.exists():
        return None
    st = cfg.stat()
    return st.st_ino, st.st_mtime_ns, cfg.read_text(), os.path.realpath(ROOT / ".venv" / "bin" / "python")


def test_setup_from_a_clean_clone_on_the_system_python(tmp_path):
    python = shutil.which("python3", path=SYSTEM_PATH)
    if python is None:
        assert os.environ.get("CI") != "true", f"no python3 in {SYSTEM_PATH}: CI must set up on the system's Python"
        pytest.skip(f"no python3 in the system's directories ({SYSTEM_PATH}): nothing to set up with")
    before = _venv_state()
    clone = _clean_clone(tmp_path / "quadarm")
    home = tmp_path / "home"
    home.mkdir()
    env = {"HOME": str(home), "PATH": SYSTEM_PATH, "LANG": "C.UTF-8", "npm_config_update_notifier": "false",
           **_caches(), **{k: os.environ[k] for k in NETWORK if k in os.environ}}

    def setup():
        r = subprocess.run(["./scripts/setup"], cwd=clone, env=env, capture_output=True, text=True, timeout=1800)
        assert r.returncode == 0, f"scripts/setup exited {r.returncode}:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
        assert "externally-managed" not in r.stderr
        return r

    setup()
    r = subprocess.run([str(clone / ".venv" / "bin" / "quadarm"), "--version"], env=env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("quadarm "), r.stdout
    # .venv stands on the system's interpreter (its home is python3's folder), a 3.11 or newer
    cfg = dict(line.split(" = ", 1) for line in (clone / ".venv" / "pyvenv.cfg").read_text().splitlines() if " = " in line)
    assert Path(cfg["home"]).resolve() == Path(python).resolve().parent, cfg
    assert tuple(int(v) for v in cfg["version_info"].split(".")[:2]) >= (3, 11), cfg
    # idempotent: a second run finds uv and the venv as the first left them
    again = setup()
    assert "installing" not in again.stderr, again.stderr
    assert _venv_state() == before, "the setup of the clone touched this work tree's .venv"
