"""Blender tests: the built extension installed into the bpy module.

bpy can be imported once per process and must not be imported by the
pure-numpy tests, so it is imported inside the fixtures here.  The user
resources (where extensions get installed) point at a temporary directory,
set before bpy's first import; the next run removes it (Blender writes into it at exit).
"""

import atexit
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
_PREFIX = "anthropose-blender-"


def _remove_stale_resources():
    """Remove the user-resource directories of earlier runs whose process is gone.  Blender writes into its own
    at exit, after every Python hook, so on bpy 4.5 and 5.3 a run's own removal at exit (atexit, below) leaves it
    behind (44 KB; a killed run's holds the installed extension and its SciPy, ~70 MB); bpy 5.0's goes."""
    for d in Path(tempfile.gettempdir()).glob(_PREFIX + "*"):
        try:
            pid = int(d.name[len(_PREFIX):].split("-")[0])
            os.kill(pid, 0)
        except ValueError:
            continue          # not one of ours (no pid in the name)
        except ProcessLookupError:
            shutil.rmtree(d, ignore_errors=True)
        except PermissionError:
            pass              # alive, another user's


if "bpy" not in sys.modules and "BLENDER_USER_RESOURCES" not in os.environ:
    _remove_stale_resources()
    _resources = tempfile.mkdtemp(prefix=f"{_PREFIX}{os.getpid()}-")
    os.environ["BLENDER_USER_RESOURCES"] = _resources
    atexit.register(shutil.rmtree, _resources, ignore_errors=True)


PKG = "bl_ext.user_default.anthropose"


def linux_zip() -> Path:
    zips = sorted((REPO / "dist").glob("anthropose-*-linux_x64.zip"))
    return zips[-1] if zips else None


@pytest.fixture(scope="session")
def extension_zip() -> Path:
    """The linux zip, built from the working tree for this session (a zip left in dist/ by an earlier
    build would test yesterday's code).  `tools/build_extension.py` caches the SciPy wheels in
    build/wheels/, so only the first build needs the network.  ``make test`` builds once and passes the
    zip to every Blender version's tier in ``ANTHROPOSE_EXTENSION_ZIP``."""
    given = os.environ.get("ANTHROPOSE_EXTENSION_ZIP")
    if given:
        assert Path(given).is_file(), f"ANTHROPOSE_EXTENSION_ZIP={given}: no such file"
        return Path(given)
    r = subprocess.run([sys.executable, str(REPO / "tools/build_extension.py")], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.fail(f"building the extension failed:\n{r.stderr[-2000:]}")
    z = linux_zip()
    assert z is not None, "tools/build_extension.py did not write dist/anthropose-*-linux_x64.zip"
    return z


def install(zip_path):
    import bpy
    r = bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default",
                                                 enable_on_install=True, overwrite=True)
    assert r == {"FINISHED"}
    return sys.modules[PKG]


def uninstall():
    import addon_utils
    import bpy
    addon_utils.disable(PKG, default_set=True)
    repo_index = [r.module for r in bpy.context.preferences.extensions.repos].index("user_default")
    assert bpy.ops.extensions.package_uninstall(repo_index=repo_index, pkg_id="anthropose") == {"FINISHED"}


@pytest.fixture(scope="session")
def addon(extension_zip):
    """The installed, enabled extension's top-level module."""
    import bpy
    mod = install(extension_zip)
    yield mod
    if PKG in bpy.context.preferences.addons:
        uninstall()


@pytest.fixture
def empty_scene(addon):
    import bpy
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene


_EXIT_STATUS = []


def pytest_sessionfinish(session, exitstatus):
    _EXIT_STATUS.append(int(exitstatus))


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """bpy 4.2 crashes (SIGSEGV) in its own teardown at interpreter exit once an extension has been installed,
    after every test has passed, and bpy 4.5 hung there once in make test (every thread in a futex wait, after
    all 26 tests had passed); leave with pytest's status instead, so a finished run is reported as it ended."""
    bpy = sys.modules.get("bpy")
    if bpy is not None and bpy.app.version[0] == 4 and _EXIT_STATUS:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS[-1])
